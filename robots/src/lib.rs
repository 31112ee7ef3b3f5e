//! locus-robots: robot bodies (unicycle, FriWalk), odometry noise, estimators (EKF, UKF, NBE),
//! uncertainty metrics and guarantees, measurement triggers (thesis ch. 6), and drives (open-loop manoeuvres and tracked reference
//! paths).
//!
//! Everything here is a pure library: no time passes and no events are scheduled. The engine
//! samples [`Body::sample_reading`] for the simulated encoders, integrates [`Command`]s for the
//! ground truth, and feeds the readings to an [`Estimator`].
#![warn(missing_docs)]

pub mod authority;
pub mod drives;
pub mod estimators;
pub mod kinematics;
pub mod metrics;
pub mod triggers;

pub use drives::{Command, ControlInput, Drive, DriveError, DriveSpec, SpeedLimits};
pub use estimators::{Estimator, EstimatorError, EstimatorSpec, Repairs, UpdateOutcome};
pub use kinematics::{Body, FriWalk, OdometryInput, TurnLimits, Unicycle};
/// The parameter error of every `validate` here; defined in `locus-sensors`, which shares it.
pub use locus_sensors::ParamError;
pub use locus_worlds::{Pose, wrap_angle};
pub use triggers::{Trigger, TriggerSpec};
