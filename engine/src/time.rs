//! Simulation time: integer nanoseconds, never accumulated floats.

use serde::{Deserialize, Serialize};
use std::fmt;

/// A point in simulated time, in nanoseconds since the start of the run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct SimTime(pub u64);

impl SimTime {
    /// The start of a run.
    pub const ZERO: SimTime = SimTime(0);

    /// From whole nanoseconds.
    pub const fn from_nanos(ns: u64) -> Self {
        SimTime(ns)
    }

    /// From seconds, rounded to the nearest nanosecond. `None` for negative, NaN or values
    /// beyond the representable range (about 584 years).
    ///
    /// The one conversion of seconds to nanoseconds above the robot models; a rate in Hz
    /// becomes a period as `from_secs_f64(1.0 / hz)` (the experiment setup's encoder and control
    /// rates).
    pub fn from_secs_f64(s: f64) -> Option<Self> {
        let ns = (s * 1e9).round();
        if ns.is_finite() && ns >= 0.0 && ns < u64::MAX as f64 { Some(SimTime(ns as u64)) } else { None }
    }

    /// Nanoseconds since the start.
    pub const fn as_nanos(self) -> u64 {
        self.0
    }

    /// Seconds since the start, for reporting and for models written in SI units.
    pub fn as_secs_f64(self) -> f64 {
        // Division (not multiplication by 1e-9, which is inexact) gives the correctly
        // rounded value: 59.9 s prints as 59.9, not 59.900000000000006.
        self.0 as f64 / 1e9
    }

    /// `self + ns`, saturating at the end of representable time.
    pub const fn plus_nanos(self, ns: u64) -> Self {
        SimTime(self.0.saturating_add(ns))
    }
}

impl fmt::Display for SimTime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{:09} s", self.0 / 1_000_000_000, self.0 % 1_000_000_000)
    }
}
