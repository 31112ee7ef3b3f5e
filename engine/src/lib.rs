//! locus-engine: where simulated time passes.
//!
//! - [`SimTime`]: integer nanoseconds, never accumulated floats;
//! - [`queue::EventQueue`]: events ordered by `(time, phase, sequence)`, so ties resolve the
//!   same way in every run;
//! - [`rng`]: random streams derived per `(seed, run, entity, purpose)`;
//! - [`physics`]: a rapier2d world in which robots are dynamic bodies driven by commanded
//!   `(v, omega)` with lateral slip removed, so walls and other robots really stop them;
//! - [`Simulation`]: the event loop (physics ticks, encoder samples feeding the estimators,
//!   control ticks, telemetry samples);
//! - [`Sink`]: how files, recordings and study metrics observe a run.
#![warn(missing_docs)]

pub mod physics;
pub mod queue;
pub mod rng;
pub mod sim;
pub mod telemetry;
pub mod time;

pub use sim::{EngineError, RobotConfig, RunReport, SimConfig, Simulation, SimulationBuilder};
pub use telemetry::{EstimateSample, NullSink, RobotInfo, RobotSample, SimEvent, Sink, Tee};
pub use time::SimTime;
