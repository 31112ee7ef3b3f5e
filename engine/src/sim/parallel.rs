//! Chunked parallel passes over the robots. Robots sharing a rate are handled by one event;
//! its per-robot work is split into contiguous chunks, run on persistent worker threads once
//! there is enough of it (this is what makes 10 000 robots run), and failures are reported for
//! the lowest robot index, so the outcome does not depend on the thread count.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind, resume_unwind};
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard, OnceLock, TryLockError};
use std::time::{Duration, Instant};

/// A dispatch to the persistent workers costs ~10-50 us here (a condition-variable wake-up
/// and the reply; spawning scoped threads per dispatch cost 0.1-0.6 ms), so a thread must get
/// at least ~0.1-0.2 ms of work: ~0.85 us per robot for an encoder sample with a UKF predict,
/// ~0.15 us per robot for a controller tick.
pub(crate) const MIN_ROBOTS_PER_THREAD_ODOMETRY: usize = 256;
/// See [`MIN_ROBOTS_PER_THREAD_ODOMETRY`].
pub(crate) const MIN_ROBOTS_PER_THREAD_CONTROL: usize = 512;

/// Runs `work(chunk, offset)` over `threads` contiguous chunks of `items` and returns the
/// failure of the lowest index. The chunks depend only on `threads` and `items.len()`, never on
/// which thread runs them (see [`run_chunks`]).
pub(crate) fn for_each_chunk<T: Send, R: Send>(
    items: &mut [T],
    threads: usize,
    min_per_thread: usize,
    work: impl Fn(&mut [T], usize) -> Option<R> + Sync,
) -> Option<R> {
    let threads = threads.min(items.len() / min_per_thread.max(1)).max(1);
    if threads == 1 {
        return work(items, 0);
    }
    let chunk = items.len().div_ceil(threads);
    let slots: Vec<Mutex<Option<&mut [T]>>> = items.chunks_mut(chunk).map(|s| Mutex::new(Some(s))).collect();
    run_chunks(slots.len(), &|c| {
        let slice = lock(&slots[c]).take().expect("each chunk runs once");
        work(slice, c * chunk)
    })
}

/// [`for_each_chunk`] over two slices of equal length split at the same indices (the robots
/// and a process's per-robot states).
pub(crate) fn for_each_chunk_zip<A: Send, B: Send, R: Send>(
    a: &mut [A],
    b: &mut [B],
    threads: usize,
    min_per_thread: usize,
    work: impl Fn(&mut [A], &mut [B], usize) -> Option<R> + Sync,
) -> Option<R> {
    debug_assert_eq!(a.len(), b.len());
    let threads = threads.min(a.len() / min_per_thread.max(1)).max(1);
    if threads == 1 {
        return work(a, b, 0);
    }
    let chunk = a.len().div_ceil(threads);
    type Pair<'s, A, B> = Mutex<Option<(&'s mut [A], &'s mut [B])>>;
    let slots: Vec<Pair<'_, A, B>> =
        a.chunks_mut(chunk).zip(b.chunks_mut(chunk)).map(|p| Mutex::new(Some(p))).collect();
    run_chunks(slots.len(), &|c| {
        let (sa, sb) = lock(&slots[c]).take().expect("each chunk runs once");
        work(sa, sb, c * chunk)
    })
}

/// Items per block of [`alongside`]'s side work: small enough to balance the threads
/// (~25 us of predicts), large enough that claiming one costs nothing next to it.
const ALONGSIDE_BLOCK: usize = 64;

/// Runs `main()` on the calling thread while `work(block, offset)` runs over blocks of
/// [`ALONGSIDE_BLOCK`] contiguous `items` on the workers (for work independent of `main`'s,
/// such as the estimator predicts beside the physics step); the calling thread claims blocks
/// too once `main` is done. Returns `main`'s result and the failure of the lowest index. The
/// blocks depend only on `items.len()`, and each block's outcome only on its items, so which
/// thread ran it changes nothing; when the workers are busy with another dispatch, `main`
/// and then every block run here.
pub(crate) fn alongside<T: Send, M: Send, R: Send>(
    main: impl FnOnce() -> M + Send,
    items: &mut [T],
    threads: usize,
    work: impl Fn(&mut [T], usize) -> Option<R> + Sync,
) -> (M, Option<R>) {
    let main = Mutex::new(Some(main));
    let main_result = Mutex::new(None);
    let blocks: Vec<Mutex<Option<&mut [T]>>> = items.chunks_mut(ALONGSIDE_BLOCK).map(|s| Mutex::new(Some(s))).collect();
    let failures: Vec<Mutex<Option<R>>> = blocks.iter().map(|_| Mutex::new(None)).collect();
    let next = AtomicUsize::new(0);
    let claim = || {
        loop {
            let b = next.fetch_add(1, Ordering::Relaxed);
            let Some(slot) = blocks.get(b) else { break };
            let block = lock(slot).take().expect("each block runs once");
            *lock(&failures[b]) = work(block, b * ALONGSIDE_BLOCK);
        }
    };
    run_chunks(threads.max(2), &|c| {
        if c == 0 {
            let f = lock(&main).take().expect("main runs once");
            *lock(&main_result) = Some(f());
        }
        claim();
        None::<()>
    });
    let main_result = main_result.into_inner().unwrap_or_else(|e| e.into_inner());
    let failure = failures.into_iter().find_map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()));
    (main_result.expect("main ran"), failure)
}

/// A lock that a panic elsewhere does not poison for us (the data is a slice or a result).
fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Runs `task(c)` for every chunk `c < chunks` and returns the first `Some` in chunk order.
/// Chunk 0 runs on the calling thread, the others on the process's persistent workers (grown
/// on demand, never shut down). While another dispatch holds the workers (two simulations
/// splitting their passes at once), every chunk runs here in turn instead: the same chunks, so
/// the same outcome. A panic in any chunk is re-raised here once every chunk has finished.
fn run_chunks<R: Send>(chunks: usize, task: &(dyn Fn(usize) -> Option<R> + Sync)) -> Option<R> {
    let results: Vec<Mutex<Option<R>>> = (0..chunks).map(|_| Mutex::new(None)).collect();
    let run = |c: usize| {
        let r = task(c);
        *lock(&results[c]) = r;
    };
    let pool = POOL.get_or_init(Pool::default);
    match pool.dispatch.try_lock() {
        // Poisoned only by a panic re-raised from an earlier dispatch: the pool is fine.
        Ok(_exclusive) => pool.run(chunks, &run),
        Err(TryLockError::Poisoned(_exclusive)) => pool.run(chunks, &run),
        Err(TryLockError::WouldBlock) => {
            // As on the workers: every chunk runs, then the first panic is re-raised.
            let mut panic = None;
            for c in 0..chunks {
                if let Err(p) = catch_unwind(AssertUnwindSafe(|| run(c))) {
                    panic.get_or_insert(p);
                }
            }
            if let Some(p) = panic {
                resume_unwind(p);
            }
        }
    }
    results.into_iter().find_map(|m| m.into_inner().unwrap_or_else(|e| e.into_inner()))
}

/// The process's workers.
static POOL: OnceLock<Pool> = OnceLock::new();

#[derive(Default)]
struct Pool {
    /// Held for the whole of a dispatch: one at a time.
    dispatch: Mutex<()>,
    state: Mutex<PoolState>,
    /// Workers wait here for a new generation.
    start: Condvar,
    /// The dispatcher waits here for `remaining == 0`.
    done: Condvar,
    /// `state.generation` and `state.remaining`, mirrored for the spinning waits of
    /// [`spin_until`] (the mutex's values stay the ones that decide).
    generation: AtomicU64,
    remaining: AtomicUsize,
}

/// How long a worker waiting for the next dispatch, or a dispatcher waiting for its workers,
/// spins before sleeping on its condition variable. Waking a sleeping thread is slow on this
/// 2-vCPU VM (the futex wake, and the hypervisor waking the halted vCPU: ~0.1 ms measured), and
/// a run's passes follow each other within microseconds, so the next one is usually caught
/// spinning; an idle pool sleeps after this long.
const SPIN: Duration = Duration::from_micros(200);

/// Spins until `ready()` or [`SPIN`] has passed (the caller then checks under the lock). On a
/// single core it returns at once: the thread it waits for could not run while it spins.
fn spin_until(ready: impl Fn() -> bool) {
    static CORES: OnceLock<usize> = OnceLock::new();
    if *CORES.get_or_init(|| std::thread::available_parallelism().map_or(1, |n| n.get())) < 2 {
        return;
    }
    let started = Instant::now();
    while started.elapsed() < SPIN {
        // The clock is read once every 64 checks: a check is a load and a pause.
        for _ in 0..64 {
            if ready() {
                return;
            }
            std::hint::spin_loop();
        }
    }
}

#[derive(Default)]
struct PoolState {
    workers: usize,
    generation: u64,
    /// The current job (`None` between dispatches) and its chunk count.
    job: Option<Job>,
    chunks: usize,
    /// Worker chunks not finished yet.
    remaining: usize,
    panic: Option<Box<dyn Any + Send>>,
}

/// A borrowed job with its lifetime erased: [`Pool::run`] does not return before every
/// worker finished with it, so it never outlives the borrow.
#[derive(Clone, Copy)]
struct Job(&'static (dyn Fn(usize) + Sync));

impl Pool {
    /// Runs `job(c)` for `c < chunks`: chunk 0 here, chunk `w + 1` on worker `w`.
    fn run(&'static self, chunks: usize, job: &(dyn Fn(usize) + Sync)) {
        let needed = chunks - 1;
        {
            let mut st = lock(&self.state);
            while st.workers < needed {
                let w = st.workers;
                std::thread::Builder::new()
                    .name(format!("locus-worker-{w}"))
                    .spawn(move || self.worker(w))
                    // Out of threads is an environment failure the run cannot go on without.
                    .expect("spawning a worker thread");
                st.workers += 1;
            }
            // SAFETY: the borrow outlives every use: this function waits below, panic or not,
            // until `remaining` is 0, i.e. every worker has returned from `job`, and clears it.
            let erased: &'static (dyn Fn(usize) + Sync) = unsafe { std::mem::transmute(job) };
            st.job = Some(Job(erased));
            st.chunks = chunks;
            st.remaining = needed;
            st.generation += 1;
            self.remaining.store(needed, Ordering::Release);
            self.generation.store(st.generation, Ordering::Release);
        }
        self.start.notify_all();
        let mine = catch_unwind(AssertUnwindSafe(|| job(0)));
        spin_until(|| self.remaining.load(Ordering::Acquire) == 0);
        let mut st = lock(&self.state);
        while st.remaining > 0 {
            st = self.done.wait(st).unwrap_or_else(|e| e.into_inner());
        }
        st.job = None;
        let theirs = st.panic.take();
        drop(st);
        if let Err(p) = mine {
            resume_unwind(p);
        }
        if let Some(p) = theirs {
            resume_unwind(p);
        }
    }

    fn worker(&self, w: usize) {
        let mut seen = 0;
        loop {
            spin_until(|| self.generation.load(Ordering::Acquire) != seen);
            let (job, chunks) = {
                let mut st = lock(&self.state);
                while st.generation == seen {
                    st = self.start.wait(st).unwrap_or_else(|e| e.into_inner());
                }
                seen = st.generation;
                (st.job, st.chunks)
            };
            let chunk = w + 1;
            let (Some(Job(job)), true) = (job, chunk < chunks) else { continue };
            let outcome = catch_unwind(AssertUnwindSafe(|| job(chunk)));
            let mut st = lock(&self.state);
            if let Err(p) = outcome {
                st.panic.get_or_insert(p);
            }
            st.remaining -= 1;
            self.remaining.store(st.remaining, Ordering::Release);
            if st.remaining == 0 {
                self.done.notify_one();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_lowest_failing_index_wins_for_any_thread_count() {
        for threads in [1, 2, 3, 8] {
            let mut items: Vec<usize> = (0..10_000).collect();
            let got = for_each_chunk(&mut items, threads, 1000, |chunk, offset| {
                chunk.iter().enumerate().find(|(_, v)| **v % 4000 == 3999).map(|(k, _)| offset + k)
            });
            assert_eq!(got, Some(3999), "threads {threads}");
        }
    }

    #[test]
    fn alongside_runs_main_and_every_block_once_and_reports_the_lowest_failure() {
        for threads in [2, 3, 8] {
            let mut items: Vec<usize> = (0..1000).collect();
            let mut main_ran = 0;
            let (main, failure) = alongside(
                || {
                    main_ran += 1;
                    "main"
                },
                &mut items,
                threads,
                |block, offset| {
                    block.iter_mut().for_each(|v| *v += 1);
                    block.iter().position(|v| *v % 300 == 0).map(|k| offset + k)
                },
            );
            assert_eq!((main, main_ran), ("main", 1));
            assert_eq!(failure, Some(299), "threads {threads}");
            assert!(items.iter().enumerate().all(|(i, v)| *v == i + 1), "every item once");
        }
        // Nothing beside main.
        let (main, failure) = alongside(|| 7, &mut Vec::<u8>::new(), 2, |_, _| Some(()));
        assert_eq!((main, failure), (7, None));
    }

    #[test]
    fn a_panic_in_a_chunk_reaches_the_caller_and_the_workers_live_on() {
        let mut items: Vec<usize> = (0..4000).collect();
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            for_each_chunk(&mut items, 4, 1000, |chunk, offset| -> Option<()> {
                assert!(offset != 2000, "chunk 2 fails");
                chunk.iter_mut().for_each(|v| *v += 1);
                None
            })
        }));
        assert!(caught.is_err());
        // The other chunks ran to the end; the next dispatch runs on the same workers.
        assert_eq!(items[0], 1);
        assert_eq!(items[3999], 4000);
        let got = for_each_chunk(&mut items, 4, 1000, |chunk, offset| chunk.first().map(|v| (*v, offset)));
        assert_eq!(got, Some((1, 0)));
    }

    #[test]
    fn with_the_workers_busy_the_chunks_run_inline_with_the_same_outcome() {
        let pool = POOL.get_or_init(Pool::default);
        let _busy = lock(&pool.dispatch);
        let mut items: Vec<usize> = (0..4000).collect();
        let got = for_each_chunk(&mut items, 4, 1000, |chunk, offset| {
            chunk.iter_mut().for_each(|v| *v += 1);
            chunk.iter().position(|v| *v % 1500 == 0).map(|k| offset + k)
        });
        assert_eq!(got, Some(1499));
        assert!(items.iter().enumerate().all(|(i, v)| *v == i + 1));
        // A panic still lets every chunk finish before it reaches the caller.
        let caught = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            for_each_chunk(&mut items, 4, 1000, |chunk, offset| -> Option<()> {
                assert!(offset != 1000, "chunk 1 fails");
                chunk.iter_mut().for_each(|v| *v += 1);
                None
            })
        }));
        assert!(caught.is_err());
        assert_eq!((items[0], items[1000], items[3999]), (2, 1001, 4001));
    }

    #[test]
    fn dispatches_from_many_threads_at_once_keep_their_outcome() {
        // Simulations running side by side: one holds the workers, the others run inline.
        std::thread::scope(|s| {
            for t in 0..4 {
                s.spawn(move || {
                    for round in 0..50 {
                        let mut items: Vec<usize> = (0..3000).collect();
                        let target = (t * 700 + round * 13) % 3000;
                        let got = for_each_chunk(&mut items, 3, 500, |chunk, offset| {
                            chunk.iter().position(|v| *v == target).map(|k| offset + k)
                        });
                        assert_eq!(got, Some(target));
                    }
                });
            }
        });
    }

    #[test]
    fn zipped_chunks_stay_aligned() {
        for threads in [1, 2, 4] {
            let mut a: Vec<usize> = (0..9000).collect();
            let mut b: Vec<usize> = vec![0; 9000];
            let r: Option<()> = for_each_chunk_zip(&mut a, &mut b, threads, 1000, |sa, sb, offset| {
                for (k, (x, y)) in sa.iter().zip(sb.iter_mut()).enumerate() {
                    assert_eq!(*x, offset + k);
                    *y = *x * 2;
                }
                None
            });
            assert!(r.is_none());
            assert!(b.iter().enumerate().all(|(i, y)| *y == 2 * i));
        }
    }
}
