//! The tracking study's parameters as an experiment writes them, and their validation.

use crate::error::InputError;
use crate::schema::{AccessSpec, Experiment, MAX_FLEET, backoff_ms, check_names, non_negative, positive};
use locus_sensors::reference::{Field, Section, Shape, Variant};
use serde::{Deserialize, Serialize};

/// Parameters of the tracking study.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackingParams {
    /// Radius of the scored guarantee `Pr[||e_xy|| < lambda]`, m.
    pub lambda_m: f64,
    /// Its required probability, in (0, 1).
    pub psi: f64,
    /// The trigger policies compared (each on the same odometry noise).
    pub policies: Vec<PolicySpec>,
    /// Variations of the setup, each run with every policy (default: one, `base`).
    #[serde(default)]
    pub variants: Vec<VariantSpec>,
    /// Runs (the first ones) whose pseudo-frequencies set a `Matched` policy's rate
    /// (default 10).
    #[serde(default = "default_calibration_runs")]
    pub calibration_runs: usize,
    /// Grid spacing of fleets made by `fleet_size`, m (default 0.8).
    #[serde(default = "default_fleet_spacing_m")]
    pub fleet_spacing_m: f64,
}

fn default_calibration_runs() -> usize {
    10
}
fn default_fleet_spacing_m() -> f64 {
    0.8
}

/// The tracking study's sections of the experiment reference.
pub const REFERENCE: &[Section] =
    &[TrackingParams::REFERENCE, PolicySpec::REFERENCE, PolicyTrigger::REFERENCE, VariantSpec::REFERENCE];

impl TrackingParams {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.tracking",
        about: "UWB tracking (thesis ch. 6): encoders fused with triggered ranging rounds, policies compared. \
                `Tracking(...)`, needs `radio`.",
        shape: Shape::Fields(&[
            Field::required("lambda_m", "number", "m", "Radius of the scored guarantee Pr[||e_xy|| < lambda]."),
            Field::required("psi", "number", "", "Its required probability, in (0, 1)."),
            Field::required(
                "policies",
                "[study.tracking.policy, ...]",
                "",
                "The trigger policies compared, each on the same odometry noise (at least one).",
            ),
            Field::with_default(
                "variants",
                "[study.tracking.variant, ...]",
                "",
                "[]",
                "Variations of the setup, each run with every policy (none: one variant, `base`). The first variant's cells are the ones a recording (`--rrd`, `--rerun`) and `--trace` show.",
            ),
            Field::with_default(
                "calibration_runs",
                "integer",
                "",
                "10",
                "Runs (the first ones) whose pseudo-frequencies set a `Matched` policy's rate.",
            ),
            Field::with_default(
                "fleet_spacing_m",
                "number",
                "m",
                "0.8",
                "Grid spacing of the fleets made by `fleet_size`.",
            ),
        ]),
    };
}

/// A named trigger policy.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicySpec {
    /// Name in outputs.
    pub name: String,
    /// The trigger.
    pub trigger: PolicyTrigger,
}

impl PolicySpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.tracking.policy",
        about: "A named trigger policy: an entry of the tracking study's `policies: [...]`.",
        shape: Shape::Fields(&[
            Field::required("name", "string", "", "Name in outputs (letters, digits, `_`, `-`; unique)."),
            Field::required("trigger", "study.tracking.trigger", "", "When the robots ask for a ranging round."),
        ]),
    };
}

/// A policy's trigger.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum PolicyTrigger {
    /// A fixed rate.
    Periodic {
        /// Hz.
        f_hz: f64,
    },
    /// The thesis's adaptive trigger (6.13).
    Guarantee {
        /// m.
        lambda_m: f64,
        /// In (0, 1).
        psi: f64,
    },
    /// The eigenvalue trigger of thesis ref. [49].
    Eigen {
        /// m.
        lambda_m: f64,
        /// In (0, 1).
        psi: f64,
    },
    /// Periodic at a statistic of another policy's pseudo-frequencies (in the same variant,
    /// over the calibration runs): thesis Fig. 6.8's periodic rates.
    Matched {
        /// The adaptive policy it is matched to.
        policy: String,
        /// Which statistic.
        statistic: Statistic,
        /// The variant whose cell of `policy` calibrates it (default: its own): e.g. a rate
        /// matched without faults, run under them.
        #[serde(default)]
        variant: Option<String>,
    },
}

impl PolicyTrigger {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.tracking.trigger",
        about: "When a robot asks for a ranging round: `trigger:` of a policy.",
        shape: Shape::Variants(&[
            Variant::fields(
                "Periodic",
                &[Field::required("f_hz", "number", "Hz", "Rate (> 0, at most 1 kHz).")],
                "At a fixed rate.",
            ),
            Variant::fields(
                "Guarantee",
                &[
                    Field::required("lambda_m", "number", "m", "Radius of the guarantee (> 0)."),
                    Field::required("psi", "number", "", "Required probability, in (0, 1)."),
                ],
                "The thesis's adaptive trigger (6.13): when Pr[||e_xy|| < lambda] would fall below psi at the next step.",
            ),
            Variant::fields(
                "Eigen",
                &[
                    Field::required("lambda_m", "number", "m", "Bound on the semi-axis (> 0)."),
                    Field::required("psi", "number", "", "Probability held by the ellipse, in (0, 1)."),
                ],
                "Thesis ref. [49]: when the psi ellipse's major semi-axis would exceed lambda at the next step.",
            ),
            Variant::fields(
                "Matched",
                &[
                    Field::required(
                        "policy",
                        "string",
                        "",
                        "The adaptive (Guarantee or Eigen) policy it is matched to.",
                    ),
                    Field::required(
                        "statistic",
                        "Min | Mean | Max | Rate",
                        "",
                        "Which statistic of its pseudo-frequencies, or (Rate) its requests per second: equal cost.",
                    ),
                    Field::optional(
                        "variant",
                        "string",
                        "",
                        "its own",
                        "The variant whose cell of that policy calibrates the rate (e.g. one without faults).",
                    ),
                ],
                "Periodic at a statistic of another policy's pseudo-frequencies over the calibration runs (Fig. 6.8).",
            ),
        ]),
    };

    /// The robots' trigger of a policy with its own parameters; `None` for `Matched`, whose
    /// rate comes from another policy's runs.
    pub fn fixed(&self) -> Option<locus_robots::TriggerSpec> {
        use locus_robots::TriggerSpec;
        match *self {
            PolicyTrigger::Periodic { f_hz } => Some(TriggerSpec::Periodic { f_hz }),
            PolicyTrigger::Guarantee { lambda_m, psi } => Some(TriggerSpec::Guarantee { lambda_m, psi }),
            PolicyTrigger::Eigen { lambda_m, psi } => Some(TriggerSpec::Eigen { lambda_m, psi }),
            PolicyTrigger::Matched { .. } => None,
        }
    }
}

/// A statistic of pseudo-frequencies.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Statistic {
    /// The smallest.
    Min,
    /// The mean.
    Mean,
    /// The largest.
    Max,
    /// Not a statistic of the pseudo-frequencies but the realised rate: requests per robot
    /// and second (a periodic policy at equal cost; retries after empty rounds make the
    /// mean pseudo-frequency much larger than it).
    Rate,
}

/// A variation of the experiment's setup; unset fields keep the experiment's values.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariantSpec {
    /// Name in outputs.
    pub name: String,
    /// Both wheels' `k`, m^1/2 (unicycles).
    #[serde(default)]
    pub k_sqrt_m: Option<f64>,
    /// Range variance `nu`, m^2 (radio and filter).
    #[serde(default)]
    pub range_variance_m2: Option<f64>,
    /// Mean bias of a range whose anchor-tag ray crosses a solid (NLOS), m; the filter is not
    /// told (see `radio.errors.nlos_bias_m`).
    #[serde(default)]
    pub nlos_bias_m: Option<f64>,
    /// The drives' (peak) speed, m/s.
    #[serde(default)]
    pub speed_mps: Option<f64>,
    /// Replace the robots by this many copies of the first one, on a grid around its start.
    #[serde(default)]
    pub fleet_size: Option<usize>,
    /// Channel access.
    #[serde(default)]
    pub access: Option<AccessSpec>,
    /// Ranging scheme.
    #[serde(default)]
    pub twr: Option<locus_sensors::uwb::TwrScheme>,
    /// Retry backoff base after an empty round, ms (see `radio.retry_backoff_ms`).
    #[serde(default)]
    pub retry_backoff_ms: Option<f64>,
    /// Whether the experiment's faults happen and whether the filters are told of them
    /// (default `Untold`: they happen, the filters do not know).
    #[serde(default)]
    pub faults: Option<FaultMode>,
}

/// How a variant meets the experiment's faults.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FaultMode {
    /// No fault happens (the baseline).
    Off,
    /// The faults happen; the filters do not know.
    Untold,
    /// The faults happen and the filters' models know of them (see `locus_engine::faults`).
    Told,
}

impl VariantSpec {
    /// Its section of the experiment reference.
    pub const REFERENCE: Section = Section {
        name: "study.tracking.variant",
        about: "A variation of the setup, an entry of `variants: [...]`; an absent field keeps the experiment's value.",
        shape: Shape::Fields(&[
            Field::required("name", "string", "", "Name in outputs (letters, digits, `_`, `-`; unique)."),
            Field::optional(
                "k_sqrt_m",
                "number",
                "m^(1/2)",
                "the robots'",
                "Both wheels' encoder noise `k` (unicycles).",
            ),
            Field::optional(
                "range_variance_m2",
                "number",
                "m^2",
                "the radio's",
                "Range variance `nu`, of the radio and of the filter.",
            ),
            Field::optional(
                "nlos_bias_m",
                "number",
                "m",
                "the radio's",
                "Mean bias of a range through a solid (NLOS); the filter is not told.",
            ),
            Field::optional("speed_mps", "number", "m/s", "the drives'", "The drives' (peak) speed."),
            Field::optional(
                "fleet_size",
                "integer",
                "",
                "the robots",
                "Replace the robots by this many copies of the first one, on a grid around its start.",
            ),
            Field::optional("access", "radio.access", "", "the radio's", "Channel access."),
            Field::optional("twr", "SsTwr | DsTwr", "", "the radio's", "Ranging scheme."),
            Field::optional(
                "retry_backoff_ms",
                "number",
                "ms",
                "the radio's",
                "Retry backoff base after an empty round (see `radio.retry_backoff_ms`).",
            ),
            Field::optional(
                "faults",
                "Off | Untold | Told",
                "",
                "Untold",
                "Whether the experiment's faults happen (Off: they do not) and whether the filters are told: Told skips \
                 anchors in an outage, widens the range variance of an NLOS burst's anchors by bias^2 + sigma^2 and a \
                 slip zone's encoder noise (see ARCHITECTURE.md, faults).",
            ),
        ]),
    };
}

impl TrackingParams {
    /// Checks every value that does not need the world; `exp` is the experiment around it.
    pub(crate) fn validate(&self, exp: &Experiment) -> Result<(), InputError> {
        let p = self;
        if exp.radio.is_none() {
            return Err(InputError::field("study", "the tracking study needs a `radio: (...)` section"));
        }
        positive("study.lambda_m", p.lambda_m)?;
        if !(p.psi > 0.0 && p.psi < 1.0) {
            return Err(InputError::field("study.psi", format!("must be in (0, 1), got {}", p.psi)));
        }
        positive("study.fleet_spacing_m", p.fleet_spacing_m)?;
        if p.calibration_runs == 0 {
            return Err(InputError::field("study.calibration_runs", "must be at least 1"));
        }
        if p.policies.is_empty() {
            return Err(InputError::field("study.policies", "must list at least one policy"));
        }
        check_names("study.policies", "policy", p.policies.iter().map(|x| x.name.as_str()))?;
        for (i, pol) in p.policies.iter().enumerate() {
            let f = |s: &str| format!("study.policies[{i}].{s}");
            if let PolicyTrigger::Matched { variant: Some(variant), .. } = &pol.trigger
                && !p.variants.iter().any(|v| &v.name == variant)
            {
                return Err(InputError::field(f("trigger.variant"), format!("no variant is named {variant:?}")));
            }
            if let PolicyTrigger::Matched { policy, .. } = &pol.trigger {
                match p.policies.iter().find(|o| &o.name == policy) {
                    Some(o) if !matches!(o.trigger, PolicyTrigger::Matched { .. } | PolicyTrigger::Periodic { .. }) => {
                    }
                    Some(_) => {
                        return Err(InputError::field(
                            f("trigger.policy"),
                            format!(
                                "policy {policy:?} has a fixed rate; match an adaptive (Guarantee or Eigen) policy"
                            ),
                        ));
                    }
                    None => {
                        return Err(InputError::field(f("trigger.policy"), format!("no policy is named {policy:?}")));
                    }
                }
                continue;
            }
            if let Some(spec) = pol.trigger.fixed() {
                spec.validate().map_err(|e| InputError::field(f(&format!("trigger.{}", e.field)), e.message))?;
            }
        }
        check_names("study.variants", "variant", p.variants.iter().map(|x| x.name.as_str()))?;
        for (i, v) in p.variants.iter().enumerate() {
            let f = |s: &str| format!("study.variants[{i}].{s}");
            if let Some(k) = v.k_sqrt_m {
                non_negative(&f("k_sqrt_m"), k)?;
            }
            if let Some(b) = v.nlos_bias_m {
                non_negative(&f("nlos_bias_m"), b)?;
            }
            if let Some(nu) = v.range_variance_m2 {
                non_negative(&f("range_variance_m2"), nu)?;
            }
            if let Some(s) = v.speed_mps {
                positive(&f("speed_mps"), s)?;
            }
            if let Some(n) = v.fleet_size
                && !(1..=MAX_FLEET).contains(&n)
            {
                return Err(InputError::field(f("fleet_size"), format!("must be between 1 and {MAX_FLEET}, got {n}")));
            }
            if let Some(a) = &v.access {
                a.validate(&f("access"))?;
            }
            if let Some(ms) = v.retry_backoff_ms {
                backoff_ms(&f("retry_backoff_ms"), ms)?;
            }
            if v.faults.is_some() && exp.faults.is_empty() {
                return Err(InputError::field(f("faults"), "the experiment lists no `faults: [...]`"));
            }
            if v.fleet_size.is_some()
                && v.faults != Some(FaultMode::Off)
                && let Some(k) = exp.faults.iter().position(crate::faults::FaultSpec::names_robots)
            {
                return Err(InputError::field(
                    f("fleet_size"),
                    format!(
                        "faults[{k}] names robots, and a fleet's robots are copies: leave `robots` out or set `faults: Off`"
                    ),
                ));
            }
        }
        Ok(())
    }
}
