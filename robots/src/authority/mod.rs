//! Probabilistic authority sharing (thesis chapter 5): a walker that steers its user along a
//! path with the law (5.5) only while that control action is *reliable* given its
//! localisation uncertainty, and hands the steering back to the user otherwise.
//!
//! - [`frenet`]: paths with a Frenet frame, the law (5.5), `Xi` and the reliability (5.11);
//! - [`users`]: what the user does with the steering (the forward speed is always theirs);
//! - [`Authority`]: the controller a [`crate::Drive::Authority`] runs at every control tick,
//!   with the hybrid switch (5.13)-(5.14) or one of the baselines ([`Policy`]).

pub mod frenet;
pub mod users;

pub use frenet::{Approach, FrenetPath, FrenetPoint, PathFollower};
pub use users::{User, UserModel};

use crate::drives::{Command, ControlInput};
use crate::metrics::chi2_2_quantile;
use locus_sensors::params::{self, ParamError};
use locus_worlds::Pose;
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

/// The hysteresis of the hybrid controller (5.14): the robot takes over when
/// `p_Gamma2 >= p2` and gives the steering back when `p_Gamma1 <= p1`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Guard {
    /// `p1*`: the reliability below which the robot disengages, in (0, 1).
    pub p1: f64,
    /// `p2*`: the reliability above which it engages, in `[p1*, 1)`.
    pub p2: f64,
    /// `Gamma_1 <= 0`: the convergence speed the robot must keep guaranteeing while in control.
    pub gamma1: f64,
    /// `Gamma_2 <= Gamma_1`: the (faster) convergence it must guarantee to take over.
    pub gamma2: f64,
}

impl Guard {
    /// Checks the probabilities and thresholds. The thesis text says `Gamma_2 > Gamma_1 >= 0`,
    /// but both its parameter sets have `Gamma_2 < Gamma_1 < 0` (-0.24 < -0.03, -0.137 <
    /// -0.004), which is what makes the switch a hysteresis: engaging asks for more than
    /// staying engaged. We require that.
    pub fn validate(&self) -> Result<(), ParamError> {
        for (f, p) in [("p1", self.p1), ("p2", self.p2)] {
            if !(p > 0.0 && p < 1.0) {
                return Err(ParamError::new(f, format!("must be a probability in (0, 1), got {p}")));
            }
        }
        if self.p1 > self.p2 {
            return Err(ParamError::new("p1", format!("must be at most p2 ({}), got {}", self.p2, self.p1)));
        }
        for (f, g) in [("gamma1", self.gamma1), ("gamma2", self.gamma2)] {
            params::finite(f, g)?;
            if g > 0.0 {
                return Err(ParamError::new(f, format!("must be <= 0 (a convergence speed of V), got {g}")));
            }
        }
        if self.gamma2 > self.gamma1 {
            return Err(ParamError::new(
                "gamma2",
                format!(
                    "must be at most gamma1 ({}): taking over asks for faster convergence than keeping control",
                    self.gamma1
                ),
            ));
        }
        Ok(())
    }
}

/// Who steers, and when.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Policy {
    /// The hybrid controller (5.13)-(5.14) on the reliabilities of the study's [`Guard`].
    Reliability,
    /// The classic controller that trusts the estimate: the robot always steers (`q = 1`).
    AlwaysRobot,
    /// No assistance: the user always steers (`q = 0`).
    AlwaysUser,
    /// The robot steers while the 95 % position ellipse's semi-major axis is below
    /// `radius_m` (a covariance-only guard, blind to the attitude error).
    CovarianceThreshold {
        /// m.
        radius_m: f64,
    },
}

impl Policy {
    /// Checks the policy's parameters.
    pub fn validate(&self) -> Result<(), ParamError> {
        match self {
            Policy::CovarianceThreshold { radius_m } => params::positive("radius_m", *radius_m),
            Policy::Reliability | Policy::AlwaysRobot | Policy::AlwaysUser => Ok(()),
        }
    }
}

/// What the controller reports at a log sample.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ControlSample {
    /// `q`: the robot steers.
    pub robot_in_control: bool,
    /// The Frenet point's arc length, m.
    pub s_m: f64,
    /// The Frenet point, m.
    pub frenet_point: [f64; 2],
    /// `p_Gamma1` and `p_Gamma2` at the last tick.
    pub p_gamma1: f64,
    /// See `p_gamma1`.
    pub p_gamma2: f64,
    /// Authority switches so far (either way).
    pub switches: u64,
    /// Time with the robot in control so far, s.
    pub robot_s: f64,
    /// When the walker crossed the finish line (the normal to the path at its end), s.
    pub finished_at_s: Option<f64>,
    /// It crossed the finish line within the goal gate.
    pub reached: bool,
}

/// The authority-sharing controller of one walker.
#[derive(Clone, Debug, PartialEq)]
pub struct Authority {
    path: FrenetPath,
    follower: PathFollower,
    guard: Guard,
    policy: Policy,
    user: User,
    omega_max_radps: f64,
    goal_radius_m: f64,
    // State.
    s_m: f64,
    s_dot_mps: f64,
    q: bool,
    p: (f64, f64),
    switches: u64,
    robot_s: f64,
    last_t_s: Option<f64>,
    /// The walker was behind the finish line at the last tick.
    behind_finish: bool,
    finished_at_s: Option<f64>,
    reached: bool,
}

/// How an [`Authority`] controller is set up.
#[derive(Clone, Debug, PartialEq)]
pub struct AuthoritySpec {
    /// The desired path.
    pub path: FrenetPath,
    /// The law (5.5).
    pub follower: PathFollower,
    /// The hysteresis (also reported for the baselines).
    pub guard: Guard,
    /// Who steers.
    pub policy: Policy,
    /// The user.
    pub user: User,
    /// Largest `|omega|` the actuators give, rad/s.
    pub omega_max_radps: f64,
    /// Half-width of the goal gate, m: the walk ends when the walker crosses the finish
    /// line (the normal to the path at its end), and the goal is reached when it crosses it
    /// within this distance of the path's end.
    pub goal_radius_m: f64,
}

impl Authority {
    /// The controller, starting with the user in control (`q = 0`) at the path's start.
    pub fn new(spec: AuthoritySpec) -> Result<Self, ParamError> {
        spec.follower.validate().map_err(|e| e.nested("follower"))?;
        spec.guard.validate().map_err(|e| e.nested("guard"))?;
        spec.policy.validate().map_err(|e| e.nested("policy"))?;
        spec.user.validate().map_err(|e| e.nested("user"))?;
        params::positive("omega_max_radps", spec.omega_max_radps)?;
        params::positive("goal_radius_m", spec.goal_radius_m)?;
        let q = matches!(spec.policy, Policy::AlwaysRobot);
        Ok(Self {
            path: spec.path,
            follower: spec.follower,
            guard: spec.guard,
            policy: spec.policy,
            user: spec.user,
            omega_max_radps: spec.omega_max_radps,
            goal_radius_m: spec.goal_radius_m,
            s_m: 0.0,
            s_dot_mps: 0.0,
            q,
            p: (0.0, 0.0),
            switches: 0,
            robot_s: 0.0,
            last_t_s: None,
            behind_finish: false,
            finished_at_s: None,
            reached: false,
        })
    }

    /// The desired path.
    pub fn path(&self) -> &FrenetPath {
        &self.path
    }

    /// The law (5.5).
    pub fn follower(&self) -> &PathFollower {
        &self.follower
    }

    /// What the controller reports now.
    pub fn sample(&self) -> ControlSample {
        ControlSample {
            robot_in_control: self.q,
            s_m: self.s_m,
            frenet_point: self.path.at(self.s_m).pose.position(),
            p_gamma1: self.p.0,
            p_gamma2: self.p.1,
            switches: self.switches,
            robot_s: self.robot_s,
            finished_at_s: self.finished_at_s,
            reached: self.reached,
        }
    }

    /// True once the walker crossed the finish line (within the gate or not).
    pub fn finished(&self) -> bool {
        self.finished_at_s.is_some()
    }

    /// True once the walker crossed the finish line within the goal gate.
    pub fn reached(&self) -> bool {
        self.reached
    }

    /// One control tick: advance the Frenet point, evaluate both reliabilities on the
    /// estimate, switch authority per the policy, and blend robot and user steering,
    /// `omega = q omega_ctrl + (1 - q) omega_user`, bounded by the actuators.
    pub fn control(&mut self, input: &mut ControlInput<'_>) -> Command {
        let estimate = input.estimate();
        self.tick(input.t_s, input.truth, estimate, Some(input.rng))
    }

    /// A tick with `estimate` (`None`: the truth, exactly known) and the user's stream
    /// (`None`: no user; the robot steers as if always in control).
    pub(crate) fn tick(
        &mut self,
        t_s: f64,
        truth: &Pose,
        estimate: Option<(Pose, Matrix3<f64>)>,
        rng: Option<&mut rand_chacha::ChaCha8Rng>,
    ) -> Command {
        let dt = self.last_t_s.map_or(0.0, |l| (t_s - l).max(0.0));
        self.last_t_s = Some(t_s);
        if self.finished_at_s.is_some() {
            return Command::default();
        }
        if self.q {
            self.robot_s += dt;
        }
        // A non-finite truth or estimate has no path to follow: stop rather than steer on NaN.
        if !truth.is_finite()
            || estimate.as_ref().is_some_and(|(p, c)| !p.is_finite() || !c.iter().all(|v| v.is_finite()))
        {
            return Command::default();
        }
        // The finish line: the normal to the path at its end, crossed forward near the end of
        // the path (a path that winds back may pass behind its own finish line earlier).
        let at_end = FrenetPath::chi(&self.path.at(self.path.length_m()), truth);
        let crossed = self.behind_finish && at_end[0] >= 0.0;
        self.behind_finish = at_end[0] < 0.0;
        if crossed && self.path.closest(truth.position()).0 >= self.path.length_m() - 2.0 * self.goal_radius_m {
            self.finished_at_s = Some(t_s);
            self.reached = at_end[1].abs() <= self.goal_radius_m;
            // The walker stands at the goal: nobody steers any more.
            self.q = false;
            return Command::default();
        }
        let v = self.user.speed_mps();
        self.s_m = (self.s_m + self.s_dot_mps * dt).clamp(0.0, self.path.length_m());
        let f = self.path.at(self.s_m);
        let (pose_hat, p) = estimate.unwrap_or((*truth, Matrix3::zeros()));
        let chi_hat = FrenetPath::chi(&f, &pose_hat);
        let j = FrenetPath::jacobian(&f);
        let p_eps = j * p * j.transpose();
        let c = f.curvature_per_m;
        self.p = (
            self.follower.reliability(self.guard.gamma1, c, &chi_hat, &p_eps),
            self.follower.reliability(self.guard.gamma2, c, &chi_hat, &p_eps),
        );
        let q = match self.policy {
            Policy::Reliability => {
                if self.q {
                    // Leave C_1 for D_1.
                    self.p.0 > self.guard.p1
                } else {
                    // D_0: engage.
                    self.p.1 >= self.guard.p2
                }
            }
            Policy::AlwaysRobot => true,
            Policy::AlwaysUser => false,
            Policy::CovarianceThreshold { radius_m } => {
                let lambda_max = p.fixed_view::<2, 2>(0, 0).symmetric_eigenvalues().max();
                (chi2_2_quantile(0.95) * lambda_max.max(0.0)).sqrt() < radius_m
            }
        };
        let q = q || rng.is_none();
        if q != self.q {
            self.switches += 1;
            self.q = q;
        }
        let omega = if self.q {
            self.follower.omega(v, c, &chi_hat)
        } else {
            match rng {
                Some(rng) => self.user.omega(t_s, truth, &self.path, &self.follower.approach, v, rng),
                None => 0.0,
            }
        };
        self.s_dot_mps = self.follower.s_dot(v, &chi_hat);
        Command { v_mps: v, omega_radps: omega.clamp(-self.omega_max_radps, self.omega_max_radps) }
    }
}

#[cfg(test)]
mod tests;
