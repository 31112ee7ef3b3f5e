//! locus-engine: where simulated time passes.
//!
//! - [`SimTime`]: integer nanoseconds, never accumulated floats;
//! - [`queue::EventQueue`]: events ordered by `(time, phase, sequence)`, so ties resolve the
//!   same way in every run;
//! - [`rng`]: random streams derived per `(seed, run, entity, purpose)`;
//! - [`physics`]: a rapier2d world in which robots are dynamic bodies driven by commanded
//!   `(v, omega)` with lateral slip removed, so walls and other robots really stop them;
//! - [`Simulation`] ([`sim`]): the core event loop (physics ticks, encoder samples feeding
//!   the estimators, control ticks with a [`locus_robots::ControlInput`], telemetry samples)
//!   and the routing to the processes;
//! - [`process`]: one module per sensor or radio, each scheduling its own events: the
//!   landmark and RGB-D cameras ([`process::camera`]), UWB ranging on a shared medium
//!   ([`process::uwb`]: frames with DW1000 airtime, collisions, ALOHA / CSMA / TDMA access,
//!   SS-/DS-TWR rounds), passive UHF RFID tags read for their radial speed
//!   ([`process::rfid`]);
//! - [`Sink`] ([`telemetry`]): how files, recordings and study metrics observe a run, and
//!   what they declare interest in.
#![warn(missing_docs)]

pub mod faults;
pub mod physics;
pub mod process;
pub mod queue;
pub mod rng;
pub mod sim;
pub mod telemetry;
pub mod time;

pub use faults::{Fault, FaultKind, FaultPlan, FaultReport, Window};
pub use process::Sensors;
pub use process::camera::CameraConfig;
pub use process::rfid::{Beam, Gen2Config, ReaderConfig, ReaderMode, ReaderStats};
pub use process::uwb::{Access, RadioConfig, RadioReport, TagConfig, TagStats};
pub use sim::Simulation;
pub use sim::config::{EngineError, RobotConfig, RunReport, SimConfig, SimulationBuilder};
pub use telemetry::{
    EstimateSample, EventKind, EventMask, Interests, NullSink, RobotInfo, RobotSample, SimEvent, Sink, Tee,
};
pub use time::SimTime;
