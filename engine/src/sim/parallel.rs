//! Chunked parallel passes over the robots. Robots sharing a rate are handled by one event;
//! its per-robot work is split into contiguous chunks on scoped threads once there is enough
//! of it (this is what makes 10 000 robots run), and failures are reported for the lowest
//! robot index, so the outcome does not depend on the thread count.

/// Spawning the scoped threads of one dispatch costs 0.1-0.6 ms here (measured), so a thread
/// must get at least ~2 ms of work: ~0.85 us per robot for an encoder sample with a UKF
/// predict, ~0.15 us per robot for a controller tick.
pub(crate) const MIN_ROBOTS_PER_THREAD_ODOMETRY: usize = 2048;
/// See [`MIN_ROBOTS_PER_THREAD_ODOMETRY`].
pub(crate) const MIN_ROBOTS_PER_THREAD_CONTROL: usize = 4096;

/// Runs `work(chunk, offset)` over `threads` contiguous chunks of `items` (scoped threads)
/// and returns the failure of the lowest index.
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
    let work = &work;
    std::thread::scope(|s| {
        let handles: Vec<_> =
            items.chunks_mut(chunk).enumerate().map(|(c, slice)| s.spawn(move || work(slice, c * chunk))).collect();
        first_failure(handles)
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
    let work = &work;
    std::thread::scope(|s| {
        let handles: Vec<_> = a
            .chunks_mut(chunk)
            .zip(b.chunks_mut(chunk))
            .enumerate()
            .map(|(c, (sa, sb))| s.spawn(move || work(sa, sb, c * chunk)))
            .collect();
        first_failure(handles)
    })
}

/// Joins the workers in chunk (= index) order and keeps the first failure.
fn first_failure<R>(handles: Vec<std::thread::ScopedJoinHandle<'_, Option<R>>>) -> Option<R> {
    let mut first = None;
    for h in handles {
        // A panic in a worker is a bug in the engine; re-raise it on this thread.
        let r = h.join().unwrap_or_else(|p| std::panic::resume_unwind(p));
        if first.is_none() {
            first = r;
        }
    }
    first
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
