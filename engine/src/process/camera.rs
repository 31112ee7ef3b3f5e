//! The landmark camera (thesis 4.1.2) and the optional RGB-D wall sensor (4.6.1), read at
//! every encoder sample right after the prediction: a landmark in view that is not missed
//! gives a pose fix (every estimator; the NBE resets to it), then the wall faces in the RGB-D
//! camera's view are fused by the Bayesian estimators. The models are
//! [`locus_sensors::camera`] and [`locus_sensors::rgbd`], the same the filters predict with.

use super::{EncoderPass, NoEvent, Process, RobotSetup};
use crate::faults::{Fault, FaultKind};
use crate::rng::{ChaCha8Rng, stream_for};
use crate::sim::config::{EngineError, SimConfig};
use crate::sim::robot::{EstimatorFailure, RobotCore};
use crate::telemetry::{EstimateSample, EventKind, EventMask};
use locus_sensors::camera::{ArucoCamera, LandmarkIndex};
use locus_sensors::rgbd::RgbdCamera;
use std::sync::Arc;

/// A robot's landmark camera and optional RGB-D wall sensor.
#[derive(Clone, Debug)]
pub struct CameraConfig {
    /// The ArUco detector: SDA, mount, miss probability, pose-fix covariance `N`.
    pub aruco: ArucoCamera,
    /// The deployed landmarks (shared by every robot).
    pub landmarks: Arc<LandmarkIndex>,
    /// The RGB-D camera measuring wall faces in its SDA (fused by the EKF and UKF; the NBE
    /// uses pose fixes only).
    pub rgbd: Option<RgbdCamera>,
    /// The cameras are read at the first encoder sample at least this long after the last
    /// reading (thesis 5.3's `Delta t`), ns; 0: at every encoder sample.
    pub reading_period_ns: u64,
}

/// A robot's cameras in a run.
pub(crate) struct CameraState {
    cfg: CameraConfig,
    /// Detection draws (misses, pose noise) and wall-measurement noise.
    rng: ChaCha8Rng,
    /// Landmarks in view (reused buffer).
    visible: Vec<u32>,
    /// The run's camera faults (blackouts, occlusions) that concern this robot, as
    /// `(fault index, fault)`.
    faults: Vec<(usize, Fault)>,
    /// No reading before this time, ns (see [`CameraConfig::reading_period_ns`]).
    next_reading_ns: u64,
    /// A detection made during the (parallel) encoder pass, reported after it: the landmark
    /// and, when the sink wants detections, the estimates just before the fix.
    detected: Option<(u32, Option<Vec<EstimateSample>>)>,
}

/// Every robot's cameras.
pub(crate) struct CameraProcess {
    /// Aligned with the robots (`None`: no camera).
    cameras: Vec<Option<Box<CameraState>>>,
}

impl CameraProcess {
    /// The cameras of `robots`; `None` when no robot has one.
    pub fn build(cfg: &SimConfig, robots: &[RobotSetup<'_>]) -> Result<Option<Self>, EngineError> {
        if robots.iter().all(|r| r.config.sensors.camera.is_none()) {
            return Ok(None);
        }
        let mut cameras = Vec::with_capacity(robots.len());
        for r in robots {
            let Some(cc) = &r.config.sensors.camera else {
                cameras.push(None);
                continue;
            };
            let index = r.index;
            cc.aruco.validate().map_err(|e| EngineError::Config {
                field: format!("robots[{index}].camera.{}", e.field),
                message: e.message,
            })?;
            if let Some(rgbd) = &cc.rgbd {
                rgbd.validate().map_err(|e| EngineError::Config {
                    field: format!("robots[{index}].camera.rgbd.{}", e.field),
                    message: e.message,
                })?;
            }
            cameras.push(Some(Box::new(CameraState {
                cfg: cc.clone(),
                rng: stream_for(cfg.seed, cfg.run, r.entity, "camera"),
                faults: (cfg.faults.faults.iter().enumerate())
                    .filter(|(_, f)| {
                        matches!(f.kind, FaultKind::CameraBlackout | FaultKind::LandmarkOcclusion { .. })
                            && f.concerns(index)
                    })
                    .map(|(k, f)| (k, f.clone()))
                    .collect(),
                visible: Vec::new(),
                next_reading_ns: 0,
                detected: None,
            })));
        }
        Ok(Some(Self { cameras }))
    }
}

impl Process for CameraProcess {
    type Event = NoEvent;

    fn on_encoder_sample(&mut self, pass: &mut EncoderPass<'_>) -> Result<(), EngineError> {
        pass.for_each(&mut self.cameras, look)
    }

    /// Reports the detections of the pass (made in parallel, reported in robot order).
    fn after_encoder_sample(&mut self, ctx: &mut super::Context<'_, NoEvent>) -> Result<(), EngineError> {
        for (robot, cam) in self.cameras.iter_mut().enumerate() {
            if let Some((landmark, before)) = cam.as_deref_mut().and_then(|c| c.detected.take()) {
                let kind = EventKind::LandmarkDetected {
                    landmark,
                    truth: ctx.poses[robot],
                    before: before.unwrap_or_default(),
                };
                ctx.emit(robot, kind);
            }
        }
        Ok(())
    }
}

/// The cameras of one robot at an encoder sample, with the body truly at `s.truth`.
fn look(r: &mut RobotCore, cam: &mut CameraState, s: &super::Sample<'_>) -> Result<(), EstimatorFailure> {
    if s.now.0 < cam.next_reading_ns {
        return Ok(());
    }
    // A blacked-out camera reads nothing (and reads again at the first sample after).
    if let Some((k, _)) =
        cam.faults.iter().find(|(_, f)| matches!(f.kind, FaultKind::CameraBlackout) && f.window.contains(s.now))
    {
        r.fault_effects[*k] += 1;
        return Ok(());
    }
    cam.next_reading_ns = s.now.0.saturating_add(cam.cfg.reading_period_ns);
    let truth = &s.truth;
    cam.cfg.aruco.visible(s.world, &cam.cfg.landmarks, truth, &mut cam.visible);
    for (k, f) in &cam.faults {
        if let FaultKind::LandmarkOcclusion { landmarks } = &f.kind
            && f.window.contains(s.now)
        {
            let before = cam.visible.len();
            cam.visible.retain(|l| !landmarks.contains(l));
            r.fault_effects[*k] += (before - cam.visible.len()) as u64;
        }
    }
    // Each landmark in view is detected independently; one detection gives the fix.
    let mut fix = None;
    for &l in &cam.visible {
        if let Some(z) = cam.cfg.aruco.detect(truth, &mut cam.rng) {
            fix = Some((l, z));
            break;
        }
    }
    if let Some((landmark, z)) = fix {
        let model = cam.cfg.aruco.model();
        let before = r.fuse(*truth, s.now, &model, &z, s.interests.wants(EventMask::LANDMARK_DETECTED))?;
        cam.detected = Some((landmark, before));
    }
    if let Some(rgbd) = &cam.cfg.rgbd {
        let walls = rgbd.visible_walls(s.world, truth);
        if !walls.is_empty() {
            let model = rgbd.model(&walls);
            let z = rgbd.measure(&walls, truth, &mut cam.rng);
            r.fuse(*truth, s.now, &model, &z, false)?;
        }
    }
    Ok(())
}
