//! Users of a walker: they always set the forward speed, and steer while they hold the
//! authority (thesis 5.3-5.4). A user sees the world as it is (the true pose), reconsiders
//! their steering every `reaction_s` and holds it in between (their reaction delay), and
//! draws their noise from the controller's own random stream.

use super::frenet::{Approach, FrenetPath};
use locus_sensors::params::{self, ParamError};
use locus_worlds::{Pose, wrap_angle};
use rand::RngExt;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// How a user steers when they hold the authority.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum UserModel {
    /// Pushes straight on, `omega_user = 0` (the thesis's simulation, 5.3).
    Neutral,
    /// Steers towards the path: turns at `gain_per_s (delta(l_y) - theta~)` plus the path's
    /// own turning `c v`, seen at the closest path point, with Gaussian noise.
    Cooperative {
        /// Time between decisions (the reaction delay), s.
        reaction_s: f64,
        /// Heading-error gain, 1/s.
        gain_per_s: f64,
        /// Standard deviation of each decision's turn rate, rad/s.
        noise_radps: f64,
    },
    /// Drifts away from the path at `drift_radps` (to a side drawn once), and after
    /// `u_turn_after_s` tries a U-turn at `u_turn_radps` (thesis 5.4, sub-path E).
    Wandering {
        /// Time between decisions, s.
        reaction_s: f64,
        /// Turn rate of the drift, rad/s.
        drift_radps: f64,
        /// Standard deviation of each decision's turn rate, rad/s.
        noise_radps: f64,
        /// When the U-turn starts (time since the start), s.
        u_turn_after_s: f64,
        /// Its turn rate, rad/s (the U-turn lasts pi / u_turn_radps).
        u_turn_radps: f64,
    },
}

/// A user: their model, their pushing speed and their state.
#[derive(Clone, Debug, PartialEq)]
pub struct User {
    model: UserModel,
    speed_mps: f64,
    next_decision_s: f64,
    held_radps: f64,
    /// The drift's side, +1 or -1 (drawn at the first decision).
    side: f64,
}

impl User {
    /// A user of `model` pushing at `speed_mps`.
    pub fn new(model: UserModel, speed_mps: f64) -> Self {
        Self { model, speed_mps, next_decision_s: 0.0, held_radps: 0.0, side: 0.0 }
    }

    /// The model.
    pub fn model(&self) -> &UserModel {
        &self.model
    }

    /// Checks the model's parameters.
    pub fn validate(&self) -> Result<(), ParamError> {
        params::positive("speed_mps", self.speed_mps)?;
        match self.model {
            UserModel::Neutral => Ok(()),
            UserModel::Cooperative { reaction_s, gain_per_s, noise_radps } => {
                params::positive("reaction_s", reaction_s)?;
                params::positive("gain_per_s", gain_per_s)?;
                params::non_negative("noise_radps", noise_radps)
            }
            UserModel::Wandering { reaction_s, drift_radps, noise_radps, u_turn_after_s, u_turn_radps } => {
                params::positive("reaction_s", reaction_s)?;
                params::non_negative("drift_radps", drift_radps)?;
                params::non_negative("noise_radps", noise_radps)?;
                params::non_negative("u_turn_after_s", u_turn_after_s)?;
                params::positive("u_turn_radps", u_turn_radps)
            }
        }
    }

    /// The forward speed, m/s.
    pub fn speed_mps(&self) -> f64 {
        self.speed_mps
    }

    /// The user's turn rate at `t_s` with the walker truly at `truth`, rad/s.
    pub fn omega(
        &mut self,
        t_s: f64,
        truth: &Pose,
        path: &FrenetPath,
        approach: &Approach,
        v_mps: f64,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> f64 {
        let (reaction_s, noise) = match self.model {
            UserModel::Neutral => return 0.0,
            UserModel::Cooperative { reaction_s, noise_radps, .. } => (reaction_s, noise_radps),
            UserModel::Wandering { reaction_s, noise_radps, .. } => (reaction_s, noise_radps),
        };
        if self.side == 0.0 {
            self.side = if rng.random::<bool>() { 1.0 } else { -1.0 };
        }
        if t_s + 1e-12 < self.next_decision_s {
            return self.held_radps;
        }
        self.next_decision_s = t_s + reaction_s;
        let jitter = Normal::new(0.0, noise).map_or(0.0, |n| n.sample(rng));
        self.held_radps = match self.model {
            UserModel::Neutral => 0.0,
            UserModel::Cooperative { gain_per_s, .. } => {
                // The user looks at the path where it is closest, not at the robot's Frenet point.
                let (s, _) = path.closest(truth.position());
                let f = path.at(s);
                let chi = FrenetPath::chi(&f, truth);
                let (delta, _, _) = approach.eval(chi[1]);
                gain_per_s * wrap_angle(delta - chi[2]) + f.curvature_per_m * v_mps + jitter
            }
            UserModel::Wandering { drift_radps, u_turn_after_s, u_turn_radps, .. } => {
                let turning = t_s >= u_turn_after_s && t_s < u_turn_after_s + PI / u_turn_radps;
                if turning { u_turn_radps * self.side } else { drift_radps * self.side + jitter }
            }
        };
        self.held_radps
    }
}
