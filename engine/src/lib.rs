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
//! - [`radio`]: the shared UWB medium (frames with DW1000 airtime, collisions, ALOHA / CSMA /
//!   TDMA access, SS-/DS-TWR rounds) and its statistics;
//! - [`Sink`]: how files, recordings and study metrics observe a run.
#![warn(missing_docs)]

pub mod physics;
pub mod queue;
pub mod radio;
pub mod rng;
pub mod sim;
pub mod telemetry;
pub mod time;

pub use radio::{Access, RadioConfig, RadioReport, TagStats};
pub use sim::{CameraConfig, EngineError, RobotConfig, RunReport, SimConfig, Simulation, SimulationBuilder, TagConfig};
pub use telemetry::{EstimateSample, NullSink, RobotInfo, RobotSample, SimEvent, Sink, Tee};
pub use time::SimTime;
