//! The event queue: a min-heap ordered by `(time, phase, sequence)`.
//!
//! `phase` orders events that fall on the same nanosecond by what they mean (physics first,
//! so sensors read the ground truth *at* that instant; then sensors, control, logging and the
//! end of the run), and `sequence` (insertion order) breaks the remaining ties. Both are
//! integers, so the order, and with it the whole run, is reproducible bit for bit.
//!
//! There is no estimation phase: a reading is fused inside the sensor event that completed
//! it (an encoder sample, a camera look, the end of a UWB round), so estimation happens in
//! [`Phase::Sensor`] and two fusions at one nanosecond apply in sequence order (see
//! [`crate::process`]). Controllers, in [`Phase::Control`], see every fusion of their instant.

use crate::time::SimTime;
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Ordering class of events that share a timestamp (lower runs first).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Phase {
    /// Physics integration up to this instant.
    Physics = 0,
    /// Sensor readings of the ground truth at this instant, the fusions they complete and
    /// the trigger decisions on them.
    Sensor = 1,
    /// Controllers computing the next command.
    Control = 2,
    /// Telemetry samples.
    Log = 3,
    /// The end of a run: after everything else at that instant, so the sample at the end
    /// time is still taken.
    End = 4,
}

struct Entry<E> {
    time: SimTime,
    phase: Phase,
    seq: u64,
    event: E,
}

impl<E> PartialEq for Entry<E> {
    fn eq(&self, other: &Self) -> bool {
        self.key() == other.key()
    }
}
impl<E> Eq for Entry<E> {}
impl<E> PartialOrd for Entry<E> {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl<E> Ord for Entry<E> {
    fn cmp(&self, other: &Self) -> Ordering {
        // BinaryHeap is a max-heap: reverse for earliest-first.
        other.key().cmp(&self.key())
    }
}
impl<E> Entry<E> {
    fn key(&self) -> (SimTime, Phase, u64) {
        (self.time, self.phase, self.seq)
    }
}

/// A deterministic priority queue of timed events.
pub struct EventQueue<E> {
    heap: BinaryHeap<Entry<E>>,
    next_seq: u64,
}

impl<E> Default for EventQueue<E> {
    fn default() -> Self {
        Self { heap: BinaryHeap::new(), next_seq: 0 }
    }
}

impl<E> EventQueue<E> {
    /// An empty queue.
    pub fn new() -> Self {
        Self::default()
    }

    /// Schedules `event` at `time` in `phase`.
    pub fn push(&mut self, time: SimTime, phase: Phase, event: E) {
        let seq = self.next_seq;
        self.next_seq += 1;
        self.heap.push(Entry { time, phase, seq, event });
    }

    /// Removes and returns the earliest event.
    pub fn pop(&mut self) -> Option<(SimTime, Phase, E)> {
        self.heap.pop().map(|e| (e.time, e.phase, e.event))
    }

    /// The time of the earliest event.
    pub fn peek_time(&self) -> Option<SimTime> {
        self.heap.peek().map(|e| e.time)
    }

    /// Number of pending events.
    pub fn len(&self) -> usize {
        self.heap.len()
    }

    /// True when no event is pending.
    pub fn is_empty(&self) -> bool {
        self.heap.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn ties_resolve_by_phase_then_insertion() {
        let mut q = EventQueue::new();
        q.push(SimTime(10), Phase::Log, "log");
        q.push(SimTime(10), Phase::Sensor, "sensor-a");
        q.push(SimTime(5), Phase::Control, "early");
        q.push(SimTime(10), Phase::Physics, "physics");
        q.push(SimTime(10), Phase::Sensor, "sensor-b");
        let order: Vec<_> = std::iter::from_fn(|| q.pop().map(|(_, _, e)| e)).collect();
        assert_eq!(order, ["early", "physics", "sensor-a", "sensor-b", "log"]);
    }

    proptest! {
        #[test]
        fn pops_in_key_order(events in proptest::collection::vec((0u64..50, 0u8..5), 0..200)) {
            let phases = [Phase::Physics, Phase::Sensor, Phase::Control, Phase::Log, Phase::End];
            let mut q = EventQueue::new();
            for (i, (t, p)) in events.iter().enumerate() {
                q.push(SimTime(*t), phases[*p as usize], i);
            }
            let mut last: Option<(SimTime, Phase, usize)> = None;
            while let Some((t, p, i)) = q.pop() {
                if let Some((lt, lp, li)) = last {
                    prop_assert!((lt, lp) < (t, p) || ((lt, lp) == (t, p) && li < i));
                }
                last = Some((t, p, i));
            }
        }
    }
}
