//! locus-sensors: measurement models and their noise.
//!
//! Every model is a pure function of the robot state. The same [`MeasurementModel`] value
//! generates simulated readings in the engine (from the true pose) and predicts readings in
//! the estimators (from sigma points or the linearisation point), so the simulated world and
//! the filter can never disagree about what a sensor measures.
#![warn(missing_docs)]

pub mod model;
pub mod uwb;

pub use model::{MeasurementModel, PoseFix, RangeToPoints};
pub use uwb::{
    DataRate, EnergyModel, Exchange, FrameKind, FrameSlot, Phy, Prf, RangeErrorModel, TwrScheme, UwbParamError,
};
