//! The Rerun telemetry sink: records run 0 of an experiment into a `.rrd` file (`--rrd`) or
//! streams it live to a Rerun viewer (`--rerun`).
//!
//! Entity layout (world frame W in metres, x right, y up; one duration timeline `sim_time`
//! taken from [`SimTime`] nanoseconds; the SDK's wall-clock `log_time` timeline is switched off):
//!
//! | entity | archetype | logged |
//! |---|---|---|
//! | `world` | Transform3D mirroring y (Rerun's 2D view draws +y downwards) | static |
//! | `world/walls` | LineStrips2D: closed outlines of walls and obstacles | static |
//! | `world/bounds` | Boxes2D: the world bounds | static |
//! | `world/anchors` | Points2D with labels | static |
//! | `world/robots/<robot>/planned_path` | LineStrips2D | static |
//! | `world/robots/<robot>/true_pose` | Points2D (body radius) + Arrows2D (heading) | each sample |
//! | `world/robots/<robot>/path` | LineStrips2D: the true path driven so far | every 0.5 s |
//! | `world/robots/<robot>/estimate/<label>/pose` | Points2D + Arrows2D | each sample |
//! | `world/robots/<robot>/estimate/<label>/cov95` | LineStrips2D: 95 % ellipse of (x, y) | each sample |
//! | `world/robots/<robot>/events` | Points2D: where this robot's events happened so far | per event |
//! | `world/robots/<robot>/uwb/links` | LineStrips2D: anchor–tag links of the last 0.1 s (green: range arrived, red: lost) | per exchange, cleared at a sample |
//! | `plots/<robot>/<label>/position_error_m` | Scalars: `‖ê_xy − p_xy‖` | each sample |
//! | `plots/<robot>/<label>/u_p_m` | Scalars: `u_p = sqrt(max eig P_xy)` (thesis 4.5) | each sample |
//! | `plots/<robot>/<label>/guarantee_probability` | Scalars: `Pr[‖e_xy‖ < lambda]` (thesis 6.13), first estimator only, when a radius is set | each sample |
//! | `plots/<robot>/uwb/ranges_fused` | Scalars (points): ranges a UWB round delivered | per round |
//! | `plots/<robot>/command/{v_mps,omega_radps}` | Scalars: the commanded speeds | each sample |
//! | `world/faults/<k>_<kind>` | LineStrips2D: a slip zone's outline while it is active | at its start, cleared at its end |
//! | `events` | TextLog: contacts, finishes, ranging requests, rounds that delivered nothing, covariance repairs, skipped estimator steps, faults starting and ending | per event |
//!
//! Adding a sensor event (a landmark detection, ...) is one new arm in
//! [`RerunSink::log_event`]: it gets the robot's [`RobotTrack`] (name, colour, last
//! position, [`RobotTrack::entity`] for new sub-entities); static facts it needs from the
//! world go into [`RunState`] when the run begins.

use std::net::{Ipv4Addr, SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context as _, anyhow, bail};
use rerun::archetypes::{
    Arrows2D, Boxes2D, LineStrips2D, Points2D, Scalars, SeriesLines, SeriesPoints, TextLog, Transform3D,
};
use rerun::blueprint::{
    Blueprint, BlueprintActivation, ContainerLike, Horizontal, Spatial2DView, Tabs, TextLogView, TimeSeriesView,
    Vertical,
};
use rerun::components::TextLogLevel;
use rerun::{AsComponents, EntityPath, EntityPathPart, RecordingStream, RecordingStreamBuilder};

use locus_engine::{EventKind, EventMask, Interests, RobotInfo, RobotSample, SimEvent, SimTime, Sink};
use locus_robots::metrics;
use locus_worlds::World;
use nalgebra::{Matrix2, Matrix3};

/// The Rerun SDK version compiled into `locus`. Rerun promises no compatibility across
/// versions, so the viewer must be exactly this version.
pub const RERUN_SDK_VERSION: &str = "0.36.3";

/// How to get a viewer of the matching version (shown in every "no viewer" error).
const VIEWER_INSTALL_HINT: &str = "install the Rerun viewer of the matching version with \
     `pip install rerun-sdk==0.36.3` or `cargo install rerun-cli@0.36.3 --locked`";

/// The one timeline of a recording: simulated time.
const TIMELINE: &str = "sim_time";

/// Rerun application id: recordings of every experiment share the viewer's blueprint memory.
const APPLICATION_ID: &str = "locus";

/// Chi-square quantile for 2 degrees of freedom at p = 0.95, `-2 ln(0.05)`: the squared
/// Mahalanobis radius of the 95 % ellipse of a 2D Gaussian.
const CHI2_2DOF_95: f64 = 5.991_464_547_107_979;

/// Segments of a covariance ellipse: 32 keeps the polygon within 0.5 % of the true ellipse
/// (1 - cos(pi/32)) at 264 bytes per ellipse; ellipses are the bulk of a recording (one per
/// estimator per sample), so this is a size/fidelity trade-off.
const ELLIPSE_SEGMENTS: usize = 32;

/// How often the driven path is re-logged. The viewer shows the latest value of an entity,
/// so a trail is a strip that grows, and each log costs its whole length: logging it at 2 Hz
/// rather than with every (10 Hz) sample keeps the recording 5x smaller for a trail that
/// lags the robot's dot by at most 0.5 s. (Logging single points and letting the view show a
/// time range would be linear, but the Rust SDK cannot set a view's visible time range yet.)
const PATH_LOG_PERIOD_NS: u64 = 500_000_000;

/// The driven path keeps a point only after the robot moved this far from the previous one,
/// so a robot standing still does not grow its path.
const PATH_MIN_STEP_M: f32 = 0.02;

/// When the driven path exceeds this many points, every other point is dropped: one path
/// log then stays under 16 KiB however long the run.
const PATH_MAX_POINTS: usize = 2048;

/// Event markers kept per robot (the oldest are dropped first).
const MAX_MARKERS: usize = 256;

/// How long a UWB anchor–tag link stays drawn. An SS-TWR exchange takes about a millisecond,
/// so one round's links (one per anchor) show together; 0.1 s makes them flash at the
/// fusion rather than pile up into a fan over the whole run. Links go away at the robot's
/// first log sample at least this long after the exchange (the viewer shows an entity's
/// latest value, so only a new log can remove them).
const LINK_FLASH_NS: u64 = 100_000_000;

/// How long to wait for a TCP answer from an already running viewer.
const VIEWER_PROBE_TIMEOUT: Duration = Duration::from_millis(300);

/// How long a freshly spawned viewer may take to listen before we give up.
const VIEWER_BIND_TIMEOUT: Duration = Duration::from_secs(15);

/// How long `finish` waits for a live viewer to take the last messages.
const GRPC_FLUSH_TIMEOUT: Duration = Duration::from_secs(60);

/// Line widths (radii, metres) and marker sizes in the world view.
const WALL_RADIUS_M: f32 = 0.02;
const BOUNDS_RADIUS_M: f32 = 0.01;
const PATH_RADIUS_M: f32 = 0.012;
const ELLIPSE_RADIUS_M: f32 = 0.008;
const ARROW_RADIUS_M: f32 = 0.012;
const ANCHOR_RADIUS_M: f32 = 0.08;
const MARKER_RADIUS_M: f32 = 0.06;
const LINK_RADIUS_M: f32 = 0.01;

const WALL_COLOR: [u8; 4] = [200, 200, 200, 255];
const BOUNDS_COLOR: [u8; 4] = [110, 110, 110, 255];
const ANCHOR_COLOR: [u8; 4] = [255, 200, 0, 255];
/// Radius of overlay points (placement candidates and landmarks), m.
const OVERLAY_RADIUS_M: f32 = 0.06;
/// Radius of overlay polylines (placement paths), m.
const OVERLAY_PATH_RADIUS_M: f32 = 0.01;

/// A stable colour per overlay layer (landmarks stand out; candidates and paths are muted).
fn overlay_color(layer: &str) -> [u8; 4] {
    match layer {
        "landmarks" => [40, 210, 80, 255],
        "candidates" => [120, 140, 170, 255],
        _ => [150, 150, 210, 160],
    }
}
const CONTACT_COLOR: [u8; 4] = [230, 40, 40, 255];
const FINISHED_COLOR: [u8; 4] = [60, 200, 90, 255];
/// Faults: their markers and a slip zone's outline.
const FAULT_COLOR: [u8; 4] = [240, 150, 20, 255];
const REQUEST_COLOR: [u8; 4] = [0, 170, 255, 255];
/// A link whose range arrived.
const LINK_OK_COLOR: [u8; 4] = [40, 210, 80, 255];
/// A link whose frame was lost.
const LINK_LOST_COLOR: [u8; 4] = [235, 50, 50, 255];

/// Tableau 10: distinct robot colours on dark and light backgrounds.
const PALETTE: [[u8; 3]; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

/// Where the recording goes.
#[derive(Debug)]
enum Target {
    /// An `.rrd` written to `partial` and renamed to `dest` by [`RerunSink::finish`].
    File { partial: PathBuf, dest: PathBuf },
    /// A viewer reached over gRPC.
    Viewer { addr: SocketAddr },
    /// An in-memory store (tests).
    #[cfg(test)]
    Memory,
}

/// Where the sink is in the experiment: only the first run 0 is recorded.
enum Phase {
    /// Run 0 has not begun yet.
    Waiting,
    /// Run 0 is being recorded.
    Recording(RunState),
    /// Run 0 has ended (or was begun twice): everything else is ignored.
    Done,
}

/// What the sink knows about the recorded run.
struct RunState {
    /// Robots by [`RobotInfo::index`] (`None` for an index no robot reported).
    robots: Vec<Option<RobotTrack>>,
    /// The latest instant anything was logged at.
    last_time: SimTime,
    /// Radius `lambda` of the plotted guarantee `Pr[‖e_xy‖ < lambda]`, m (`None`: not plotted).
    guarantee_radius_m: Option<f64>,
}

/// Per-robot entity paths, styling and accumulated state.
struct RobotTrack {
    /// Robot name from the experiment.
    name: String,
    /// `world/robots/<robot>`.
    base: EntityPath,
    /// Colour of the true pose and path.
    color: [u8; 4],
    /// Drawn radius of the body (the collision radius), metres.
    body_radius_m: f32,
    /// Length of heading arrows, metres.
    arrow_len_m: f32,
    true_pose: EntityPath,
    path: EntityPath,
    events: EntityPath,
    command_v: EntityPath,
    command_omega: EntityPath,
    estimators: Vec<EstimatorTrack>,
    /// The estimators' labels, in [`RobotInfo::estimators`] order.
    estimator_labels: Vec<String>,
    trail: Trail,
    /// The last logged true position, where events are marked.
    last_position: Option<[f32; 2]>,
    markers: Vec<Marker>,
    /// `world/robots/<robot>/uwb/links`.
    uwb_links: EntityPath,
    /// `plots/<robot>/uwb/ranges_fused`.
    ranges_fused: EntityPath,
    /// The links drawn now (exchanges of the last [`LINK_FLASH_NS`]), oldest first.
    links: Vec<Link>,
    /// `world/robots/<robot>/rfid/reads`.
    rfid_reads: EntityPath,
    /// The RFID reads drawn now (antenna to tag, the last [`LINK_FLASH_NS`]), oldest first.
    reads: Vec<Link>,
}

impl RobotTrack {
    /// `world/robots/<robot>/<parts...>`, each part escaped (names may contain anything).
    fn entity(&self, parts: &[&str]) -> EntityPath {
        let mut all: Vec<EntityPathPart> = self.base.iter().cloned().collect();
        all.extend(parts.iter().map(|p| EntityPathPart::new(*p)));
        EntityPath::new(all)
    }
}

/// Per-estimator entity paths and colour.
struct EstimatorTrack {
    pose: EntityPath,
    cov95: EntityPath,
    error: EntityPath,
    u_p: EntityPath,
    /// `plots/<robot>/<label>/guarantee_probability` (logged for the first estimator only).
    guarantee: EntityPath,
    color: [u8; 4],
}

/// One UWB two-way ranging exchange, drawn from the anchor to the tag.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Link {
    /// When the exchange ended.
    t: SimTime,
    anchor: [f32; 2],
    tag: [f32; 2],
    /// A range arrived (otherwise a frame was lost).
    arrived: bool,
}

impl RobotTrack {
    /// Drops the links older than [`LINK_FLASH_NS`] at `t`; true when any was dropped.
    fn expire_links(&mut self, t: SimTime) -> bool {
        let before = self.links.len();
        self.links.retain(|l| t.as_nanos().saturating_sub(l.t.as_nanos()) < LINK_FLASH_NS);
        self.links.len() != before
    }

    /// Logs the links drawn now; an empty set clears the entity.
    fn log_links(&self, rec: &RecordingStream) -> Result<(), String> {
        log_link_set(rec, &self.uwb_links, &self.links)
    }

    /// Drops the RFID reads older than [`LINK_FLASH_NS`] at `t` and logs what is left when
    /// anything changed (`added`: a read was just pushed).
    fn refresh_reads(&mut self, rec: &RecordingStream, t: SimTime, added: bool) -> Result<(), String> {
        let before = self.reads.len();
        self.reads.retain(|l| t.as_nanos().saturating_sub(l.t.as_nanos()) < LINK_FLASH_NS);
        if added || self.reads.len() != before { log_link_set(rec, &self.rfid_reads, &self.reads) } else { Ok(()) }
    }
}

/// Logs a set of links (green: arrived, red: lost); an empty set clears the entity.
fn log_link_set(rec: &RecordingStream, path: &EntityPath, links: &[Link]) -> Result<(), String> {
    let result = if links.is_empty() {
        rec.log(path.clone(), &LineStrips2D::clear_fields())
    } else {
        let color = |l: &Link| if l.arrived { LINK_OK_COLOR } else { LINK_LOST_COLOR };
        rec.log(
            path.clone(),
            &LineStrips2D::new(links.iter().map(|l| [l.anchor, l.tag]))
                .with_colors(links.iter().map(color))
                .with_radii([LINK_RADIUS_M]),
        )
    };
    result.map_err(|e| e.to_string())
}

/// The true path driven so far, thinned.
#[derive(Default)]
struct Trail {
    points: Vec<[f32; 2]>,
    /// The latest position, drawn as the tip even when too close to the last kept point.
    tip: Option<[f32; 2]>,
    last_logged: Option<SimTime>,
    /// A position arrived since the last log.
    dirty: bool,
}

impl Trail {
    fn push(&mut self, p: [f32; 2]) {
        self.tip = Some(p);
        self.dirty = true;
        let far_enough = self.points.last().is_none_or(|q| (p[0] - q[0]).hypot(p[1] - q[1]) >= PATH_MIN_STEP_M);
        if far_enough {
            self.points.push(p);
            if self.points.len() > PATH_MAX_POINTS {
                // Keep even indices (the start survives) and the newest point.
                let last = p;
                let mut i = 0;
                self.points.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                if self.points.last() != Some(&last) {
                    self.points.push(last);
                }
            }
        }
    }

    fn due(&self, t: SimTime) -> bool {
        self.dirty && self.last_logged.is_none_or(|l| t.as_nanos().saturating_sub(l.as_nanos()) >= PATH_LOG_PERIOD_NS)
    }

    /// The strip to draw: kept points plus the tip.
    fn strip(&self) -> Vec<[f32; 2]> {
        let mut s = self.points.clone();
        if let Some(tip) = self.tip
            && s.last() != Some(&tip)
        {
            s.push(tip);
        }
        s
    }
}

/// A place where something happened to a robot.
#[derive(Clone, Copy)]
struct Marker {
    position: [f32; 2],
    label: &'static str,
    color: [u8; 4],
}

/// How one event is shown: a log line and, optionally, a marker at the robot.
struct EventNote {
    robot: usize,
    level: &'static str,
    text: String,
    marker: Option<(&'static str, [u8; 4])>,
}

/// A [`Sink`] that records run 0 of an experiment for the Rerun viewer.
///
/// Logging errors cannot surface through [`Sink`] (its methods return nothing); the first one
/// is kept and returned by [`RerunSink::finish`]. Runs must reach one sink sequentially
/// (`begin_run` .. `end_run`); calls belonging to runs other than the first run 0 are ignored.
pub struct RerunSink {
    /// `None` only after `finish` took it.
    rec: Option<RecordingStream>,
    target: Target,
    phase: Phase,
    first_error: Option<String>,
    /// See [`RerunSink::with_guarantee_radius`].
    guarantee_radius_m: Option<f64>,
}

impl std::fmt::Debug for RerunSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RerunSink").field("target", &self.target).finish_non_exhaustive()
    }
}

impl RerunSink {
    /// A sink writing an `.rrd` recording to `path`.
    ///
    /// The data goes to a hidden temporary file next to `path` (same directory, so the final
    /// rename is atomic) and only [`RerunSink::finish`] renames it to `path`: a killed run
    /// leaves no half-written `.rrd` behind. Missing parent directories are created.
    pub fn to_file(path: &Path) -> anyhow::Result<Self> {
        let file_name =
            path.file_name().with_context(|| format!("Rerun recording path {} has no file name", path.display()))?;
        let dir = match path.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("cannot create the directory {} for the Rerun recording", dir.display()))?;
        let mut partial_name = std::ffi::OsString::from(".");
        partial_name.push(file_name);
        partial_name.push(format!(".{}.partial", std::process::id()));
        let partial = dir.join(partial_name);
        let rec = builder()
            .save(&partial)
            .with_context(|| format!("cannot create the Rerun recording {}", partial.display()))?;
        Ok(Self::from_stream(rec, Target::File { partial, dest: path.to_path_buf() }))
    }

    /// A sink streaming to a live Rerun viewer.
    ///
    /// Connects over gRPC to a viewer already listening at the default address
    /// (`127.0.0.1:9876`); otherwise starts the `rerun` executable found on `PATH` and waits
    /// (at most 15 s) for it to listen. Fails at once, without trying to connect, when neither
    /// exists, with an error saying how to install a viewer of the matching version.
    pub fn spawn_or_connect() -> anyhow::Result<Self> {
        let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, rerun::DEFAULT_SERVER_PORT));
        if !is_listening(addr) {
            let exe = find_executable_on_path("rerun").ok_or_else(|| {
                anyhow!(
                    "--rerun needs a Rerun viewer (version {RERUN_SDK_VERSION}), but none is \
                     listening at {addr} and no `rerun` executable is on PATH: \
                     {VIEWER_INSTALL_HINT}, or record to a file with --rrd FILE and open it \
                     later with `rerun FILE`"
                )
            })?;
            let opts = rerun::SpawnOptions {
                port: addr.port(),
                executable_path: Some(exe.to_string_lossy().into_owned()),
                // We wait ourselves: the SDK's own wait asserts in debug builds.
                wait_for_bind: false,
                ..Default::default()
            };
            rerun::spawn(&opts)
                .map_err(|e| anyhow!("cannot start the Rerun viewer {}: {e}\n{VIEWER_INSTALL_HINT}", exe.display()))?;
            let started = Instant::now();
            while !is_listening(addr) {
                if started.elapsed() > VIEWER_BIND_TIMEOUT {
                    bail!(
                        "started the Rerun viewer {} but it did not listen at {addr} within {} s; \
                         is it version {RERUN_SDK_VERSION}? ({VIEWER_INSTALL_HINT})",
                        exe.display(),
                        VIEWER_BIND_TIMEOUT.as_secs()
                    );
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        }
        let rec = builder()
            .connect_grpc_opts(format!("rerun+http://{addr}/proxy"))
            .with_context(|| format!("cannot connect to the Rerun viewer at {addr}"))?;
        Ok(Self::from_stream(rec, Target::Viewer { addr }))
    }

    /// A sink around an open recording stream.
    fn from_stream(rec: RecordingStream, target: Target) -> Self {
        // Simulated time is the only clock of a recording: no wall-clock or tick timelines.
        rec.set_log_time_enabled(false);
        rec.set_log_tick_enabled(false);
        Self { rec: Some(rec), target, phase: Phase::Waiting, first_error: None, guarantee_radius_m: None }
    }

    /// Also plots, at every log sample, the probability `Pr[‖e_xy‖ < lambda_m]` that the
    /// first estimator's position error is within `lambda_m` metres, computed from its
    /// covariance (thesis (6.13), [`metrics::prob_within_radius`]) as
    /// `plots/<robot>/<label>/guarantee_probability`. Takes effect for runs that begin after
    /// the call; a `lambda_m` that is not a positive finite number plots nothing.
    pub fn with_guarantee_radius(mut self, lambda_m: f64) -> Self {
        self.guarantee_radius_m = (lambda_m.is_finite() && lambda_m > 0.0).then_some(lambda_m);
        self
    }

    /// Flushes everything and closes the recording: for a file, writes its footer and renames
    /// the temporary file to the requested path; for a viewer, waits (at most 60 s) until it
    /// received everything. Returns the first logging error of the run, if any.
    pub fn finish(mut self) -> anyhow::Result<()> {
        let rec = self.rec.take().context("Rerun sink finished twice")?;
        if let Phase::Recording(state) = &mut self.phase {
            // A run that never reached `end_run` (an engine error) still gets its last path.
            let t = state.last_time;
            let result = flush_paths(&rec, state, t, true);
            note(&mut self.first_error, result);
        }
        let flushed = match &self.target {
            Target::Viewer { addr } => rec
                .flush_with_timeout(GRPC_FLUSH_TIMEOUT)
                .map_err(|e| anyhow!("cannot deliver the recording to the Rerun viewer at {addr}: {e}")),
            _ => rec.flush_blocking().map_err(|e| anyhow!("cannot write the Rerun recording: {e}")),
        };
        // Dropping the last handle joins the writer thread, which writes the .rrd footer.
        drop(rec);
        flushed?;
        if let Some(e) = self.first_error.take() {
            bail!("Rerun logging failed: {e}");
        }
        if let Target::File { partial, dest } = &self.target {
            std::fs::rename(partial, dest).with_context(|| {
                format!("cannot move the Rerun recording {} to {}", partial.display(), dest.display())
            })?;
        }
        Ok(())
    }

    /// Logs one event (the place to add new [`EventKind`]s).
    fn log_event(rec: &RecordingStream, state: &mut RunState, t: SimTime, event: &SimEvent) -> Result<(), String> {
        let err = |e: rerun::RecordingStreamError| e.to_string();
        state.last_time = state.last_time.max(t);
        set_time(rec, t);
        let name = |i: usize| state.robot_name(i);
        let robot = &event.robot;
        let note = match &event.kind {
            EventKind::Contact { other_robot } => EventNote {
                robot: *robot,
                level: TextLogLevel::WARN,
                text: match other_robot {
                    Some(o) => format!("{} touched robot {}", name(*robot), name(*o)),
                    None => format!("{} touched a wall or obstacle", name(*robot)),
                },
                marker: Some(("contact", CONTACT_COLOR)),
            },
            EventKind::DriveFinished => EventNote {
                robot: *robot,
                level: TextLogLevel::INFO,
                text: format!("{} finished its drive", name(*robot)),
                marker: Some(("finished", FINISHED_COLOR)),
            },
            EventKind::RangingRequested => EventNote {
                robot: *robot,
                level: TextLogLevel::INFO,
                text: format!("{} requests a UWB ranging round", name(*robot)),
                marker: Some(("uwb", REQUEST_COLOR)),
            },
            EventKind::Ranging { anchor_position, tag_position, range_m, .. } => {
                let Some(track) = state.robots.get_mut(*robot).and_then(Option::as_mut) else {
                    return Ok(());
                };
                if !anchor_position.iter().chain(tag_position).all(|v| v.is_finite()) {
                    return Ok(());
                }
                track.expire_links(t);
                track.links.push(Link {
                    t,
                    anchor: to_f32(*anchor_position),
                    tag: to_f32(*tag_position),
                    arrived: range_m.is_some(),
                });
                return track.log_links(rec);
            }
            EventKind::LandmarkDetected { landmark, .. } => EventNote {
                robot: *robot,
                level: TextLogLevel::INFO,
                text: format!("{} detected landmark {landmark}", name(*robot)),
                marker: Some(("landmark", REQUEST_COLOR)),
            },
            EventKind::RangingDone { requested, asked, ranges, .. } => {
                let Some(track) = state.robots.get(*robot).and_then(Option::as_ref) else {
                    return Ok(());
                };
                rec.log(track.ranges_fused.clone(), &Scalars::single(*ranges as f64)).map_err(err)?;
                if *ranges > 0 {
                    // Rounds that delivered show in the plot; only a wasted round is news.
                    return Ok(());
                }
                let waited_ms = t.as_nanos().saturating_sub(requested.as_nanos()) as f64 * 1e-6;
                EventNote {
                    robot: *robot,
                    level: TextLogLevel::WARN,
                    text: format!(
                        "{}: UWB round got no range from the {asked} anchors asked ({waited_ms:.1} ms after the request); nothing fused",
                        track.name
                    ),
                    marker: None,
                }
            }
            EventKind::TagRead { tag_position, antenna_position, range_m, .. } => {
                let Some(track) = state.robots.get_mut(*robot).and_then(Option::as_mut) else {
                    return Ok(());
                };
                if !tag_position.iter().chain(antenna_position).all(|v| v.is_finite()) {
                    return Ok(());
                }
                track.reads.push(Link {
                    t,
                    anchor: to_f32(*tag_position),
                    tag: to_f32(*antenna_position),
                    arrived: true,
                });
                // The antenna's read range around it, where the reads come from.
                if let Some(r) = range_m.filter(|r| r.is_finite() && *r > 0.0) {
                    let ring: Vec<[f32; 2]> = (0..=RANGE_SEGMENTS)
                        .map(|k| {
                            let a = std::f64::consts::TAU * k as f64 / RANGE_SEGMENTS as f64;
                            to_f32([antenna_position[0] + r * a.cos(), antenna_position[1] + r * a.sin()])
                        })
                        .collect();
                    let strip = LineStrips2D::new([ring]).with_radii([LINK_RADIUS_M]).with_colors([RANGE_COLOR]);
                    rec.log(track.entity(&["rfid", "range"]), &strip).map_err(err)?;
                }
                return track.refresh_reads(rec, t, true);
            }
            EventKind::CovarianceRepaired { estimator, covariance, innovation } => EventNote {
                robot: *robot,
                level: TextLogLevel::WARN,
                text: format!(
                    "{}: {} repaired a covariance that was not positive semi-definite ({covariance} P, {innovation} S)",
                    name(*robot),
                    state.estimator_label(*robot, *estimator)
                ),
                marker: None,
            },
            EventKind::EstimatorStepRejected { estimator, reason } => EventNote {
                robot: *robot,
                level: TextLogLevel::ERROR,
                text: format!(
                    "{}: {} skipped a step, its estimate unchanged: {reason}",
                    name(*robot),
                    state.estimator_label(*robot, *estimator)
                ),
                marker: None,
            },
            EventKind::FaultStarted { fault, kind, region } => {
                let path = format!("world/faults/{fault}_{kind}");
                if region.len() >= 3 && region.iter().flatten().all(|v| v.is_finite()) {
                    // A slip zone: its outline while it is active.
                    let mut ring: Vec<[f32; 2]> = region.iter().map(|v| to_f32(*v)).collect();
                    ring.push(ring[0]);
                    let strip = LineStrips2D::new([ring]).with_radii([WALL_RADIUS_M]).with_colors([FAULT_COLOR]);
                    rec.log(path, &strip).map_err(err)?;
                }
                EventNote {
                    robot: *robot,
                    level: TextLogLevel::WARN,
                    text: format!("fault {fault} ({kind}) starts for {}", name(*robot)),
                    marker: Some(("fault", FAULT_COLOR)),
                }
            }
            EventKind::FaultEnded { fault, kind } => {
                rec.log(format!("world/faults/{fault}_{kind}"), &LineStrips2D::clear_fields()).map_err(err)?;
                EventNote {
                    robot: *robot,
                    level: TextLogLevel::INFO,
                    text: format!("fault {fault} ({kind}) ends for {}", name(*robot)),
                    marker: None,
                }
            }
            // Kinds added by new processes show up here once they have a presentation.
            _ => return Ok(()),
        };
        rec.log("events", &TextLog::new(note.text).with_level(note.level)).map_err(err)?;
        let Some((label, color)) = note.marker else {
            return Ok(());
        };
        let Some(track) = state.robots.get_mut(note.robot).and_then(Option::as_mut) else {
            return Ok(());
        };
        let Some(position) = track.last_position else {
            return Ok(());
        };
        if track.markers.len() == MAX_MARKERS {
            track.markers.remove(0);
        }
        track.markers.push(Marker { position, label, color });
        let markers = Points2D::new(track.markers.iter().map(|m| m.position))
            .with_labels(track.markers.iter().map(|m| m.label))
            .with_colors(track.markers.iter().map(|m| m.color))
            .with_radii([MARKER_RADIUS_M]);
        rec.log(track.events.clone(), &markers).map_err(err)
    }
}

impl Drop for RerunSink {
    fn drop(&mut self) {
        // Close the stream first (joins the writer), then remove the temporary file if it is
        // still there: not finished, or `finish` failed. After a successful `finish` it has
        // been renamed, so there is nothing to remove.
        drop(self.rec.take());
        if let Target::File { partial, .. } = &self.target {
            let _ = std::fs::remove_file(partial);
        }
    }
}

impl Sink for RerunSink {
    fn interests(&self) -> Interests {
        Interests { planned_paths: true, events: EventMask::ALL }
    }

    fn overlay(&mut self, run: usize, layer: &str, points: &[[f64; 2]], paths: &[Vec<[f64; 2]>]) {
        if run != 0 {
            return;
        }
        let Some(rec) = &self.rec else { return };
        let err = |e: rerun::RecordingStreamError| e.to_string();
        let path = format!("world/overlays/{layer}");
        let result = (|| -> Result<(), String> {
            if !points.is_empty() {
                let pts = points.iter().filter(|p| p.iter().all(|v| v.is_finite())).map(|p| to_f32(*p));
                rec.log_static(
                    path.clone(),
                    &Points2D::new(pts).with_radii([OVERLAY_RADIUS_M]).with_colors([overlay_color(layer)]),
                )
                .map_err(err)?;
            }
            if !paths.is_empty() {
                let strips: Vec<Vec<[f32; 2]>> =
                    paths.iter().filter(|p| p.len() >= 2).map(|p| p.iter().map(|q| to_f32(*q)).collect()).collect();
                rec.log_static(
                    format!("{path}/paths"),
                    &LineStrips2D::new(strips).with_radii([OVERLAY_PATH_RADIUS_M]).with_colors([overlay_color(layer)]),
                )
                .map_err(err)?;
            }
            Ok(())
        })();
        note(&mut self.first_error, result);
    }

    fn begin_run(&mut self, run: usize, world: &World, robots: &[RobotInfo]) {
        if run != 0 || !matches!(self.phase, Phase::Waiting) {
            return;
        }
        let Some(rec) = &self.rec else { return };
        let state = RunState::new(robots, self.guarantee_radius_m);
        let result = log_static(rec, world, robots, &state);
        note(&mut self.first_error, result);
        self.phase = Phase::Recording(state);
    }

    fn sample(&mut self, t: SimTime, sample: &RobotSample<'_>) {
        let (Some(rec), Phase::Recording(state)) = (&self.rec, &mut self.phase) else {
            return;
        };
        let result = log_sample(rec, state, t, sample);
        note(&mut self.first_error, result);
    }

    fn event(&mut self, t: SimTime, event: &SimEvent) {
        let (Some(rec), Phase::Recording(state)) = (&self.rec, &mut self.phase) else {
            return;
        };
        let result = Self::log_event(rec, state, t, event);
        note(&mut self.first_error, result);
    }

    fn end_run(&mut self, run: usize, t: SimTime) {
        if run != 0 {
            return;
        }
        let (Some(rec), Phase::Recording(state)) = (&self.rec, &mut self.phase) else {
            return;
        };
        let result = flush_paths(rec, state, t, true);
        note(&mut self.first_error, result);
        self.phase = Phase::Done;
    }
}

impl RunState {
    fn new(robots: &[RobotInfo], guarantee_radius_m: Option<f64>) -> Self {
        let len = robots.iter().map(|r| r.index + 1).max().unwrap_or(0);
        let mut tracks: Vec<Option<RobotTrack>> = (0..len).map(|_| None).collect();
        for info in robots {
            tracks[info.index] = Some(RobotTrack::new(info));
        }
        Self { robots: tracks, last_time: SimTime::ZERO, guarantee_radius_m }
    }

    fn robot_name(&self, i: usize) -> String {
        match self.robots.get(i).and_then(Option::as_ref) {
            Some(t) => t.name.clone(),
            None => format!("robot #{i}"),
        }
    }

    /// Robot `i`'s estimator `k`, by label.
    fn estimator_label(&self, i: usize, k: usize) -> String {
        match self.robots.get(i).and_then(Option::as_ref).and_then(|t| t.estimator_labels.get(k)) {
            Some(label) => label.clone(),
            None => format!("estimator #{k}"),
        }
    }
}

impl RobotTrack {
    fn new(info: &RobotInfo) -> Self {
        let base = path_of(&["world", "robots", &info.name]);
        let rgb = PALETTE[info.index % PALETTE.len()];
        let color = [rgb[0], rgb[1], rgb[2], 255];
        let radius = if info.radius_m.is_finite() && info.radius_m > 0.0 { info.radius_m as f32 } else { 0.15 };
        let mut track = Self {
            name: info.name.clone(),
            color,
            body_radius_m: radius,
            arrow_len_m: 2.0 * radius,
            true_pose: EntityPath::root(),
            path: EntityPath::root(),
            events: EntityPath::root(),
            command_v: path_of(&["plots", &info.name, "command", "v_mps"]),
            command_omega: path_of(&["plots", &info.name, "command", "omega_radps"]),
            estimators: Vec::new(),
            estimator_labels: info.estimators.clone(),
            trail: Trail::default(),
            last_position: None,
            markers: Vec::new(),
            uwb_links: EntityPath::root(),
            ranges_fused: path_of(&["plots", &info.name, "uwb", "ranges_fused"]),
            links: Vec::new(),
            rfid_reads: EntityPath::root(),
            reads: Vec::new(),
            base,
        };
        track.uwb_links = track.entity(&["uwb", "links"]);
        track.rfid_reads = track.entity(&["rfid", "reads"]);
        track.true_pose = track.entity(&["true_pose"]);
        track.path = track.entity(&["path"]);
        track.events = track.entity(&["events"]);
        track.estimators = info
            .estimators
            .iter()
            .enumerate()
            .map(|(k, label)| EstimatorTrack {
                pose: track.entity(&["estimate", label, "pose"]),
                cov95: track.entity(&["estimate", label, "cov95"]),
                error: path_of(&["plots", &info.name, label, "position_error_m"]),
                u_p: path_of(&["plots", &info.name, label, "u_p_m"]),
                guarantee: path_of(&["plots", &info.name, label, "guarantee_probability"]),
                color: estimator_color(rgb, k),
            })
            .collect();
        track
    }
}

/// A recording stream builder with the settings every target shares.
fn builder() -> RecordingStreamBuilder {
    // `enabled(true)`: the user asked for a recording, whatever the `RERUN` variable says.
    RecordingStreamBuilder::new(APPLICATION_ID).enabled(true)
}

/// Keeps the first error.
fn note(first: &mut Option<String>, result: Result<(), String>) {
    if let Err(e) = result
        && first.is_none()
    {
        *first = Some(e);
    }
}

/// Sets the `sim_time` of the calling thread's next logs.
fn set_time(rec: &RecordingStream, t: SimTime) {
    rec.set_time(TIMELINE, Duration::from_nanos(t.as_nanos()));
}

/// An entity path from unescaped parts.
fn path_of(parts: &[&str]) -> EntityPath {
    EntityPath::new(parts.iter().map(|p| EntityPathPart::new(*p)).collect())
}

fn to_f32(p: [f64; 2]) -> [f32; 2] {
    [p[0] as f32, p[1] as f32]
}

/// The colour of estimator `k` of a robot with colour `rgb`: alternately lighter and darker
/// shades, so estimates stay recognisably "that robot's" yet tell apart.
fn estimator_color(rgb: [u8; 3], k: usize) -> [u8; 4] {
    let amount = 0.45 + 0.15 * (k / 2) as f32;
    let toward: f32 = if k.is_multiple_of(2) { 255.0 } else { 0.0 };
    let mix = |c: u8| (c as f32 + (toward - c as f32) * amount.min(0.9)).round() as u8;
    [mix(rgb[0]), mix(rgb[1]), mix(rgb[2]), 255]
}

/// A polyline closed by repeating its first point (unless it already ends there).
fn closed(outline: &[[f64; 2]]) -> Vec<[f32; 2]> {
    let mut s: Vec<[f32; 2]> = outline.iter().map(|p| to_f32(*p)).collect();
    if let (Some(first), Some(last)) = (s.first().copied(), s.last())
        && *last != first
    {
        s.push(first);
    }
    s
}

/// The static part of a recording: world geometry, planned paths, plot styles, the layout.
fn log_static(rec: &RecordingStream, world: &World, robots: &[RobotInfo], state: &RunState) -> Result<(), String> {
    let err = |e: rerun::RecordingStreamError| e.to_string();
    rec.send_recording_name(format!("{} (run 0)", world.name())).map_err(err)?;
    // Rerun's 2D view draws +y downwards; mirroring `world` shows W with y up. Entities keep
    // their true coordinates (the selection panel shows the logged values).
    rec.log_static("world", &Transform3D::from_scale([1.0, -1.0, 1.0])).map_err(err)?;

    let outlines: Vec<Vec<[f32; 2]>> =
        world.outline_polylines().iter().filter(|o| o.len() >= 2).map(|o| closed(o)).collect();
    rec.log_static("world/walls", &LineStrips2D::new(outlines).with_radii([WALL_RADIUS_M]).with_colors([WALL_COLOR]))
        .map_err(err)?;

    let b = world.bounds();
    let size = [(b.max[0] - b.min[0]) as f32, (b.max[1] - b.min[1]) as f32];
    rec.log_static(
        "world/bounds",
        &Boxes2D::from_mins_and_sizes([to_f32(b.min)], [size])
            .with_radii([BOUNDS_RADIUS_M])
            .with_colors([BOUNDS_COLOR])
            .with_labels([world.name()])
            .with_show_labels(false),
    )
    .map_err(err)?;

    let anchors = world.anchors();
    rec.log_static(
        "world/anchors",
        &Points2D::new(anchors.iter().map(|a| to_f32(a.position)))
            .with_labels(anchors.iter().map(|a| {
                // Planar worlds give every anchor height 0: only a real height is worth a label.
                if a.height_m == 0.0 { a.name.clone() } else { format!("{} (h {:.2} m)", a.name, a.height_m) }
            }))
            .with_colors([ANCHOR_COLOR])
            .with_radii([ANCHOR_RADIUS_M])
            .with_show_labels(true),
    )
    .map_err(err)?;

    for info in robots {
        let Some(track) = state.robots.get(info.index).and_then(Option::as_ref) else {
            continue;
        };
        let planned: Vec<[f32; 2]> = info.planned_path.iter().map(|p| to_f32(*p)).collect();
        let strips: Vec<Vec<[f32; 2]>> = if planned.len() >= 2 { vec![planned] } else { Vec::new() };
        let mut faint = track.color;
        faint[3] = 110;
        rec.log_static(
            track.entity(&["planned_path"]),
            &LineStrips2D::new(strips).with_radii([PATH_RADIUS_M]).with_colors([faint]),
        )
        .map_err(err)?;
        for (label, est) in info.estimators.iter().zip(&track.estimators) {
            // The error is a thin line, its bound u_p a wide translucent one of the same colour:
            // the error should stay under the band.
            let mut band = est.color;
            band[3] = 140;
            let series = |what: &str, color: [u8; 4], width: f32| {
                SeriesLines::new().with_names([format!("{label}: {what}")]).with_colors([color]).with_widths([width])
            };
            rec.log_static(est.error.clone(), &series("‖e_xy‖ (m)", est.color, 1.5)).map_err(err)?;
            rec.log_static(est.u_p.clone(), &series("u_p (m)", band, 4.0)).map_err(err)?;
        }
        if let (Some(lambda_m), Some(label), Some(est)) =
            (state.guarantee_radius_m, info.estimators.first(), track.estimators.first())
        {
            rec.log_static(
                est.guarantee.clone(),
                &SeriesLines::new()
                    .with_names([format!("{label}: Pr[‖e_xy‖ < {lambda_m} m]")])
                    .with_colors([est.color])
                    .with_widths([1.5]),
            )
            .map_err(err)?;
        }
        if !world.anchors().is_empty() {
            rec.log_static(
                track.ranges_fused.clone(),
                &SeriesPoints::new().with_names(["UWB ranges fused"]).with_colors([track.color]),
            )
            .map_err(err)?;
        }
        rec.log_static(track.command_v.clone(), &SeriesLines::new().with_names(["v (m/s)"]).with_colors([track.color]))
            .map_err(err)?;
        rec.log_static(
            track.command_omega.clone(),
            &SeriesLines::new()
                .with_names(["omega (rad/s)"])
                .with_colors([estimator_color([track.color[0], track.color[1], track.color[2]], 1)]),
        )
        .map_err(err)?;
    }

    layout(robots, state.guarantee_radius_m.is_some(), !world.anchors().is_empty())
        .send(rec, BlueprintActivation { make_active: true, make_default: true })
        .map_err(err)
}

/// The default viewer layout: the world on the left; on the right one tab per robot (its
/// estimators' error against their `u_p`; below, when plotted, the guarantee probability and
/// the ranges each UWB round fused, each on its own axis since their scales differ), the
/// commanded speeds, and the event log.
fn layout(robots: &[RobotInfo], guarantee: bool, uwb: bool) -> Blueprint {
    // Origin `/`, not `world`: the y-mirroring transform sits on `world` and applies only
    // to views that look at `world` from above it.
    let world = Spatial2DView::new("world").with_origin(EntityPath::root()).with_contents(["+ /world/**"]);
    let mut plots: Vec<ContainerLike> = robots
        .iter()
        .map(|r| {
            let origin = path_of(&["plots", &r.name]);
            let probability = r
                .estimators
                .first()
                .filter(|_| guarantee)
                .map(|label| path_of(&["plots", &r.name, label, "guarantee_probability"]).to_string());
            let mut errors =
                vec!["+ $origin/**".to_owned(), "- $origin/command/**".to_owned(), "- $origin/uwb/**".to_owned()];
            errors.extend(probability.iter().map(|p| format!("- {p}")));
            let errors =
                TimeSeriesView::new(format!("{}: error (m)", r.name)).with_origin(origin.clone()).with_contents(errors);
            let mut views: Vec<ContainerLike> = vec![errors.into()];
            if let Some(p) = &probability {
                let view = TimeSeriesView::new(format!("{}: Pr[‖e_xy‖ < lambda]", r.name))
                    .with_origin(origin.clone())
                    .with_contents([format!("+ {p}")]);
                views.push(view.into());
            }
            if uwb {
                let view = TimeSeriesView::new(format!("{}: UWB ranges fused", r.name))
                    .with_origin(origin.clone())
                    .with_contents(["+ $origin/uwb/**"]);
                views.push(view.into());
            }
            if views.len() == 1 {
                return views.remove(0);
            }
            let shares: Vec<f32> = (0..views.len()).map(|k| if k == 0 { 2.0 } else { 1.0 }).collect();
            Vertical::new(views).with_name(r.name.clone()).with_row_shares(shares).into()
        })
        .collect();
    let commands: Vec<String> =
        robots.iter().map(|r| format!("+ {}/**", path_of(&["plots", &r.name, "command"]))).collect();
    plots.push(TimeSeriesView::new("commands").with_origin(path_of(&["plots"])).with_contents(commands).into());
    let right: Vec<ContainerLike> =
        vec![Tabs::new(plots).into(), TextLogView::new("events").with_origin(path_of(&["events"])).into()];
    Blueprint::new(
        Horizontal::new([world.into(), Vertical::new(right).with_row_shares([2.0, 1.0]).into()])
            .with_column_shares([3.0, 2.0]),
    )
}

/// One robot's sample.
fn log_sample(rec: &RecordingStream, state: &mut RunState, t: SimTime, s: &RobotSample<'_>) -> Result<(), String> {
    let err = |e: rerun::RecordingStreamError| e.to_string();
    state.last_time = state.last_time.max(t);
    let Some(track) = state.robots.get_mut(s.robot).and_then(Option::as_mut) else {
        return Ok(());
    };
    set_time(rec, t);
    let truth = s.true_pose;
    if truth.is_finite() {
        let p = to_f32(truth.position());
        log_pose(
            rec,
            &track.true_pose,
            p,
            truth.theta_rad,
            track.body_radius_m,
            track.arrow_len_m,
            track.color,
            &track.name,
        )?;
        track.last_position = Some(p);
        track.trail.push(p);
    }
    if !track.links.is_empty() && track.expire_links(t) {
        track.log_links(rec)?;
    }
    if !track.reads.is_empty() {
        track.refresh_reads(rec, t, false)?;
    }
    if let (Some(lambda_m), Some(est), Some(e)) =
        (state.guarantee_radius_m, s.estimates.first(), track.estimators.first())
    {
        let p = metrics::prob_within_radius(&metrics::position_block(&est.covariance), lambda_m);
        // NaN: a non-finite or indefinite covariance, which has no probability to plot.
        if p.is_finite() {
            rec.log(e.guarantee.clone(), &Scalars::single(p)).map_err(err)?;
        }
    }
    for (est, e) in s.estimates.iter().zip(&track.estimators) {
        let pose = est.pose;
        if !pose.is_finite() {
            continue;
        }
        let p = to_f32(pose.position());
        log_pose(rec, &e.pose, p, pose.theta_rad, 0.25 * track.body_radius_m, 0.8 * track.arrow_len_m, e.color, "")?;
        let c = &est.covariance;
        let (a, b, d) = (c[(0, 0)], 0.5 * (c[(0, 1)] + c[(1, 0)]), c[(1, 1)]);
        if let Some(ellipse) = covariance_ellipse(pose.position(), [a, b, d], CHI2_2DOF_95, ELLIPSE_SEGMENTS) {
            rec.log(
                e.cov95.clone(),
                &LineStrips2D::new([ellipse]).with_radii([ELLIPSE_RADIUS_M]).with_colors([e.color]),
            )
            .map_err(err)?;
        }
        if truth.is_finite() {
            let error_m = (pose.x_m - truth.x_m).hypot(pose.y_m - truth.y_m);
            rec.log(e.error.clone(), &Scalars::single(error_m)).map_err(err)?;
        }
        if let Some(u_p) = position_uncertainty_m([a, b, d]) {
            rec.log(e.u_p.clone(), &Scalars::single(u_p)).map_err(err)?;
        }
    }
    if s.command_v_mps.is_finite() {
        rec.log(track.command_v.clone(), &Scalars::single(s.command_v_mps)).map_err(err)?;
    }
    if s.command_omega_radps.is_finite() {
        rec.log(track.command_omega.clone(), &Scalars::single(s.command_omega_radps)).map_err(err)?;
    }
    if let Some(c) = &s.control {
        log_authority(rec, track, truth, c)?;
    }
    if track.trail.due(t) {
        log_trail(rec, track, t)?;
    }
    Ok(())
}

/// Who steers and why (an authority drive, thesis ch. 5): a ring on the walker coloured by
/// `q` (green: the robot steers, grey: the user), the Frenet point the controller tracks, and
/// both reliabilities and `q` over time.
fn log_authority(
    rec: &RecordingStream,
    track: &RobotTrack,
    truth: locus_robots::Pose,
    c: &locus_engine::telemetry::ControlSample,
) -> Result<(), String> {
    let err = |e: rerun::RecordingStreamError| e.to_string();
    let color = if c.robot_in_control { ROBOT_STEERS_COLOR } else { USER_STEERS_COLOR };
    if truth.is_finite() {
        let ring = Points2D::new([to_f32(truth.position())])
            .with_radii([1.3 * track.body_radius_m])
            .with_colors([color])
            .with_labels([if c.robot_in_control { "robot steers" } else { "user steers" }]);
        rec.log(track.entity(&["authority", "steering"]), &ring).map_err(err)?;
    }
    if c.frenet_point.iter().all(|v| v.is_finite()) {
        let dot = Points2D::new([to_f32(c.frenet_point)]).with_radii([MARKER_RADIUS_M]).with_colors([color]);
        rec.log(track.entity(&["authority", "frenet_point"]), &dot).map_err(err)?;
    }
    let plot = |what: &str| path_of(&["plots", &track.name, "authority", what]);
    rec.log(plot("q"), &Scalars::single(if c.robot_in_control { 1.0 } else { 0.0 })).map_err(err)?;
    for (what, p) in [("p_gamma1", c.p_gamma1), ("p_gamma2", c.p_gamma2)] {
        if p.is_finite() {
            rec.log(plot(what), &Scalars::single(p)).map_err(err)?;
        }
    }
    Ok(())
}

/// Segments of a reader's range circle.
const RANGE_SEGMENTS: usize = 48;
/// Colour of a reader's range circle.
const RANGE_COLOR: [u8; 4] = [90, 140, 220, 120];

/// Ring colour while the robot steers (authority drives).
const ROBOT_STEERS_COLOR: [u8; 4] = [40, 170, 60, 200];
/// Ring colour while the user steers.
const USER_STEERS_COLOR: [u8; 4] = [140, 140, 140, 160];

/// A pose as a dot and a heading arrow on one entity.
#[allow(clippy::too_many_arguments)] // One call site per pose kind; a struct would only rename them.
fn log_pose(
    rec: &RecordingStream,
    entity: &EntityPath,
    p: [f32; 2],
    theta_rad: f64,
    radius_m: f32,
    arrow_len_m: f32,
    color: [u8; 4],
    label: &str,
) -> Result<(), String> {
    let mut dot = Points2D::new([p]).with_radii([radius_m]).with_colors([color]);
    if !label.is_empty() {
        dot = dot.with_labels([label]);
    }
    let v = [arrow_len_m * theta_rad.cos() as f32, arrow_len_m * theta_rad.sin() as f32];
    let arrow = Arrows2D::from_vectors([v]).with_origins([p]).with_radii([ARROW_RADIUS_M]).with_colors([color]);
    rec.log(entity.clone(), &[&dot as &dyn AsComponents, &arrow]).map_err(|e| e.to_string())
}

fn log_trail(rec: &RecordingStream, track: &mut RobotTrack, t: SimTime) -> Result<(), String> {
    let strip = track.trail.strip();
    track.trail.last_logged = Some(t);
    track.trail.dirty = false;
    if strip.len() < 2 {
        return Ok(());
    }
    rec.log(track.path.clone(), &LineStrips2D::new([strip]).with_radii([PATH_RADIUS_M]).with_colors([track.color]))
        .map_err(|e| e.to_string())
}

/// Logs every path that changed since its last log (`force`: regardless of the period).
fn flush_paths(rec: &RecordingStream, state: &mut RunState, t: SimTime, force: bool) -> Result<(), String> {
    set_time(rec, t);
    for track in state.robots.iter_mut().flatten() {
        if track.trail.dirty && (force || track.trail.due(t)) {
            log_trail(rec, track, t)?;
        }
    }
    Ok(())
}

/// `u_p = sqrt(max eig P_xy)` (thesis eq. 4.5, [`metrics::u_p`]); `None` for a non-finite
/// covariance. Slightly negative eigenvalues (round-off of a PSD matrix) count as zero.
fn position_uncertainty_m([a, b, d]: [f64; 3]) -> Option<f64> {
    [a, b, d].iter().all(|v| v.is_finite()).then(|| metrics::u_p(&Matrix3::new(a, b, 0.0, b, d, 0.0, 0.0, 0.0, 0.0)))
}

/// The closed polygon `{ x : (x - c)^T P^-1 (x - c) = chi2 }` of the covariance `P = [[a, b],
/// [b, d]]` around `center`, with `segments` sides; `None` for a non-finite covariance.
/// A degenerate (rank-deficient) `P` gives a flat ellipse, not an error.
fn covariance_ellipse(center: [f64; 2], p_xy: [f64; 3], chi2: f64, segments: usize) -> Option<Vec<[f32; 2]>> {
    if !p_xy.iter().chain(&center).all(|v| v.is_finite()) || segments < 3 {
        return None;
    }
    let (major, minor, phi) = metrics::ellipse_axes(&Matrix2::new(p_xy[0], p_xy[1], p_xy[1], p_xy[2]))?;
    let (s1, s2) = (chi2.sqrt() * major, chi2.sqrt() * minor);
    let (sin_phi, cos_phi) = phi.sin_cos();
    Some(
        (0..=segments)
            .map(|k| {
                // k = segments repeats k = 0 exactly, closing the strip.
                let t = std::f64::consts::TAU * (k % segments) as f64 / segments as f64;
                let (u, v) = (s1 * t.cos(), s2 * t.sin());
                [(center[0] + cos_phi * u - sin_phi * v) as f32, (center[1] + sin_phi * u + cos_phi * v) as f32]
            })
            .collect(),
    )
}

/// True when something accepts TCP connections at `addr`.
fn is_listening(addr: SocketAddr) -> bool {
    TcpStream::connect_timeout(&addr, VIEWER_PROBE_TIMEOUT).is_ok()
}

/// The first executable file called `name` in the directories of `path_var` (a `PATH` value).
fn find_executable_in(path_var: &std::ffi::OsStr, name: &str) -> Option<PathBuf> {
    let file_name = format!("{name}{}", std::env::consts::EXE_SUFFIX);
    std::env::split_paths(path_var).map(|dir| dir.join(&file_name)).find(|p| is_executable(p))
}

/// The first executable file called `name` on `PATH`.
fn find_executable_on_path(name: &str) -> Option<PathBuf> {
    find_executable_in(&std::env::var_os("PATH")?, name)
}

#[cfg(unix)]
fn is_executable(p: &Path) -> bool {
    use std::os::unix::fs::PermissionsExt as _;
    std::fs::metadata(p).is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

#[cfg(not(unix))]
fn is_executable(p: &Path) -> bool {
    p.is_file()
}

#[cfg(test)]
mod tests {
    use super::*;
    use locus_engine::EstimateSample;
    use locus_worlds::Pose;
    use nalgebra::{Matrix2, Matrix3, SymmetricEigen};
    use rerun::log::{Chunk, LogMsg};
    use std::collections::{BTreeMap, BTreeSet};

    fn test_world() -> World {
        // A built-in world with walls and UWB anchors.
        let world = World::builtin("uwb_arena").expect("built-in world");
        assert!(!world.anchors().is_empty() && !world.outline_polylines().is_empty());
        world
    }

    fn infos() -> Vec<RobotInfo> {
        ["r/0", "r1"] // a name with a slash must stay one path part
            .iter()
            .enumerate()
            .map(|(i, n)| RobotInfo {
                index: i,
                name: (*n).into(),
                body: "unicycle",
                radius_m: 0.2,
                planned_path: vec![[1.0, 1.0], [3.0, 1.0]],
                estimators: vec!["ukf".into(), "nbe".into()],
            })
            .collect()
    }

    /// Drives a sink through a 2 s run 0 (10 Hz samples, one contact, one finish, two UWB
    /// rounds of robot 0: one at 0.3 s with one range arrived and one lost, one at 1.0 s that
    /// delivers nothing) and a run 1.
    fn drive(sink: &mut RerunSink) {
        let world = test_world();
        let robots = infos();
        let cov = Matrix3::new(0.04, 0.01, 0.0, 0.01, 0.02, 0.0, 0.0, 0.0, 0.01);
        for run in [0, 1] {
            sink.begin_run(run, &world, &robots);
            for k in 0..=20u64 {
                let t = SimTime(k * 100_000_000);
                for r in 0..robots.len() {
                    let x = 1.0 + 0.05 * k as f64 + run as f64 * 10.0;
                    let est = [
                        EstimateSample { pose: Pose::new(x + 0.1, 1.0, 0.0), covariance: cov },
                        EstimateSample { pose: Pose::new(x, 1.2, 0.1), covariance: 4.0 * cov },
                    ];
                    let sample = RobotSample {
                        robot: r,
                        true_pose: Pose::new(x, 1.0 + r as f64, 0.0),
                        estimates: &est,
                        command_v_mps: 0.5,
                        command_omega_radps: 0.0,
                        control: None,
                    };
                    sink.sample(t, &sample);
                }
                if k == 5 {
                    sink.event(t, &SimEvent { robot: 0, kind: EventKind::Contact { other_robot: Some(1) } });
                }
                if k == 3 || k == 10 {
                    sink.event(t, &SimEvent { robot: 0, kind: EventKind::RangingRequested });
                    let tag = [1.0 + 0.05 * k as f64, 1.0];
                    let ranges: &[Option<f64>] = if k == 3 { &[Some(2.0), None] } else { &[None] };
                    for (a, range_m) in ranges.iter().enumerate() {
                        let te = SimTime(t.as_nanos() + 1_000_000 * (a as u64 + 1));
                        let anchor_position = world.anchors()[a].position;
                        let ranging = SimEvent {
                            robot: 0,
                            kind: EventKind::Ranging {
                                anchor: a,
                                anchor_position,
                                tag_position: tag,
                                range_m: *range_m,
                            },
                        };
                        sink.event(te, &ranging);
                    }
                    let done = SimEvent {
                        robot: 0,
                        kind: EventKind::RangingDone {
                            requested: t,
                            asked: ranges.len(),
                            ranges: ranges.iter().flatten().count(),
                            truth: Pose::new(tag[0], tag[1], 0.0),
                            before: Vec::new(),
                        },
                    };
                    sink.event(SimTime(t.as_nanos() + 3_000_000), &done);
                }
            }
            sink.event(SimTime(2_000_000_000), &SimEvent { robot: 1, kind: EventKind::DriveFinished });
            sink.end_run(run, SimTime(2_000_000_000));
        }
    }

    /// What a recording holds: per entity, its components, timelines and row count.
    #[derive(Default, Debug)]
    struct EntityInfo {
        components: BTreeSet<String>,
        timelines: BTreeSet<String>,
        static_rows: usize,
        temporal_rows: usize,
    }

    fn recorded() -> BTreeMap<String, EntityInfo> {
        let (rec, storage) = builder().memory().expect("memory stream");
        let mut sink = RerunSink::from_stream(rec, Target::Memory).with_guarantee_radius(0.2);
        drive(&mut sink);
        sink.finish().expect("finish");
        let mut out: BTreeMap<String, EntityInfo> = BTreeMap::new();
        for msg in storage.take() {
            let LogMsg::ArrowMsg(store, arrow) = msg else {
                continue;
            };
            if store.kind() != rerun::StoreKind::Recording {
                continue;
            }
            let chunk = Chunk::from_arrow_msg(&arrow).expect("decodable chunk");
            let info = out.entry(chunk.entity_path().to_string()).or_default();
            info.components.extend(chunk.component_descriptors().map(|d| d.component.to_string()));
            info.timelines.extend(chunk.timelines().keys().map(|t| t.to_string()));
            if chunk.is_static() {
                info.static_rows += chunk.num_rows();
            } else {
                info.temporal_rows += chunk.num_rows();
            }
        }
        out
    }

    #[test]
    fn recording_has_the_documented_entities_with_the_right_archetypes() {
        let rec = recorded();
        let has = |entity: &str, component: &str| {
            let info = rec.get(entity).unwrap_or_else(|| panic!("missing {entity}; have {:?}", rec.keys()));
            assert!(info.components.contains(component), "{entity} lacks {component}: {:?}", info.components);
            info
        };
        for (entity, component) in [
            ("/world", "Transform3D:scale"),
            ("/world/walls", "LineStrips2D:strips"),
            ("/world/bounds", "Boxes2D:half_sizes"),
            ("/world/anchors", "Points2D:labels"),
            ("/world/robots/r1/planned_path", "LineStrips2D:strips"),
        ] {
            let info = has(entity, component);
            assert!(info.static_rows > 0 && info.temporal_rows == 0, "{entity} must be static: {info:?}");
        }
        // 21 samples of run 0 only: run 1 must not leak into the recording.
        for robot in ["/world/robots/r\\/0", "/world/robots/r1"] {
            let pose = has(&format!("{robot}/true_pose"), "Points2D:positions");
            assert!(pose.components.contains("Arrows2D:vectors"));
            assert_eq!(pose.temporal_rows, 21, "{robot}: one true pose per sample of run 0");
            assert_eq!(pose.timelines, BTreeSet::from(["sim_time".to_owned()]), "no wall-clock timeline");
            for label in ["ukf", "nbe"] {
                has(&format!("{robot}/estimate/{label}/pose"), "Arrows2D:origins");
                assert_eq!(has(&format!("{robot}/estimate/{label}/cov95"), "LineStrips2D:strips").temporal_rows, 21);
            }
            // Path: at t = 0, every 0.5 s after, and at the end of the run.
            let path = has(&format!("{robot}/path"), "LineStrips2D:strips");
            assert!((4..=6).contains(&path.temporal_rows), "{robot}: path rows {}", path.temporal_rows);
        }
        for plot in ["/plots/r\\/0/ukf/position_error_m", "/plots/r1/nbe/u_p_m", "/plots/r1/command/v_mps"] {
            let info = has(plot, "Scalars:scalars");
            assert_eq!(info.temporal_rows, 21, "{plot}");
            assert!(info.components.contains("SeriesLines:names"), "{plot} has a legend name");
        }
        // Contact, finish, two ranging requests and the round that delivered nothing.
        assert_eq!(has("/events", "TextLog:text").temporal_rows, 5, "events of run 0");
        assert_eq!(has("/world/robots/r\\/0/events", "Points2D:positions").temporal_rows, 3, "contact, 2 requests");
        // Round 1: two links (0.301 s, 0.302 s), cleared at the sample at 0.5 s (the one at
        // 0.4 s is 0.099 s after the first link); round 2: one link, cleared at 1.2 s.
        let links = has("/world/robots/r\\/0/uwb/links", "LineStrips2D:strips");
        assert!(links.components.contains("LineStrips2D:colors"));
        assert_eq!(links.temporal_rows, 5, "3 link logs and 2 clears");
        assert!(!rec.contains_key("/world/robots/r1/uwb/links"), "robot r1 never ranged");
        let fused = has("/plots/r\\/0/uwb/ranges_fused", "Scalars:scalars");
        assert_eq!(fused.temporal_rows, 2, "one value per round");
        assert!(fused.components.contains("SeriesPoints:names"));
        for robot in ["r\\/0", "r1"] {
            let p = has(&format!("/plots/{robot}/ukf/guarantee_probability"), "Scalars:scalars");
            assert_eq!(p.temporal_rows, 21, "{robot}: one probability per sample");
            assert!(p.components.contains("SeriesLines:names"));
            assert!(!rec.contains_key(&format!("/plots/{robot}/nbe/guarantee_probability")), "first estimator only");
        }
        assert!(has("/world/robots/r1/events", "Points2D:labels").temporal_rows == 1);
        for (entity, info) in &rec {
            assert!(!info.timelines.contains("log_time"), "{entity} carries wall-clock time");
        }
    }

    #[test]
    fn to_file_renames_on_finish_and_leaves_nothing_when_dropped() {
        let dir = tempfile::tempdir().expect("tempdir");
        let dest = dir.path().join("sub").join("q.rrd");
        let mut sink = RerunSink::to_file(&dest).expect("create");
        drive(&mut sink);
        assert!(!dest.exists(), "the .rrd appears only on finish");
        sink.finish().expect("finish");
        let bytes = std::fs::read(&dest).expect("written");
        assert_eq!(&bytes[..4], b"RRF2", "Rerun file magic (re_log_encoding::RRD_FOURCC)");
        let left: Vec<_> = std::fs::read_dir(dest.parent().expect("parent")).expect("dir").collect();
        assert_eq!(left.len(), 1, "only q.rrd remains: {left:?}");

        let dest2 = dir.path().join("killed.rrd");
        let mut sink = RerunSink::to_file(&dest2).expect("create");
        drive(&mut sink);
        drop(sink);
        let left: Vec<_> = std::fs::read_dir(dir.path()).expect("dir").map(|e| e.expect("entry").file_name()).collect();
        assert_eq!(left, vec![std::ffi::OsString::from("sub")], "an unfinished recording leaves no file");
    }

    #[test]
    fn to_file_reports_an_unwritable_location() {
        let dir = tempfile::tempdir().expect("tempdir");
        let blocker = dir.path().join("file");
        std::fs::write(&blocker, b"x").expect("write");
        let err = RerunSink::to_file(&blocker.join("q.rrd")).expect_err("a file is not a directory");
        assert!(format!("{err:#}").contains("directory"), "{err:#}");
    }

    #[test]
    fn advertised_viewer_version_is_the_compiled_sdk_version() {
        assert_eq!(rerun::build_info().version.to_string(), RERUN_SDK_VERSION);
        assert!(VIEWER_INSTALL_HINT.contains(&format!("rerun-sdk=={RERUN_SDK_VERSION}")));
        assert!(VIEWER_INSTALL_HINT.contains(&format!("rerun-cli@{RERUN_SDK_VERSION}")));
    }

    #[test]
    fn chi_square_quantile_is_that_of_95_percent() {
        // For 2 dof the chi-square CDF is 1 - exp(-x/2), so the 0.95 quantile is -2 ln 0.05.
        assert!((CHI2_2DOF_95 - (-2.0 * 0.05f64.ln())).abs() < 1e-12);
    }

    fn matrices() -> Vec<[f64; 3]> {
        vec![
            [0.04, 0.0, 0.01],
            [0.01, 0.0, 0.04],
            [0.03, 0.012, 0.02],
            [0.02, -0.015, 0.03],
            [1e-6, 0.0, 1e-6],
            [2.0, 1.9, 2.0],
        ]
    }

    #[test]
    fn ellipse_points_lie_on_the_chi_square_contour() {
        let center = [3.0, -2.0];
        for p in matrices() {
            let pts = covariance_ellipse(center, p, CHI2_2DOF_95, ELLIPSE_SEGMENTS).expect("finite");
            assert_eq!(pts.len(), ELLIPSE_SEGMENTS + 1);
            assert_eq!(pts[0], pts[ELLIPSE_SEGMENTS], "closed strip");
            let inv = Matrix2::new(p[0], p[1], p[1], p[2]).try_inverse().expect("PD");
            for q in &pts {
                let d = nalgebra::Vector2::new(q[0] as f64 - center[0], q[1] as f64 - center[1]);
                let m2 = (d.transpose() * inv * d)[0];
                // Points are f32: ~1e-7 relative on coordinates of a few metres, amplified by
                // the inverse covariance; 1e-3 relative still tells a wrong axis or angle (which
                // is off by tens of percent).
                assert!((m2 / CHI2_2DOF_95 - 1.0).abs() < 1e-3, "P = {p:?}: m2 = {m2}");
            }
        }
    }

    #[test]
    fn u_p_is_the_root_of_the_largest_eigenvalue() {
        for p in matrices() {
            let eig = SymmetricEigen::new(Matrix2::new(p[0], p[1], p[1], p[2]));
            let expected = eig.eigenvalues.max().sqrt();
            let got = position_uncertainty_m(p).expect("finite");
            // Closed form vs. iterative eigen-solver: both are accurate to a few ulps.
            assert!((got - expected).abs() < 1e-12 * expected.max(1.0), "{p:?}: {got} vs {expected}");
        }
        assert_eq!(position_uncertainty_m([-1e-18, 0.0, -1e-18]), Some(0.0), "round-off negatives clamp to 0");
        assert_eq!(position_uncertainty_m([f64::NAN, 0.0, 1.0]), None);
        assert!(covariance_ellipse([0.0, 0.0], [f64::INFINITY, 0.0, 1.0], CHI2_2DOF_95, 8).is_none());
    }

    #[test]
    fn links_last_exactly_the_flash_time() {
        let mut track = RobotTrack::new(&infos()[0]);
        assert_eq!(track.uwb_links.to_string(), "/world/robots/r\\/0/uwb/links");
        let link = |ms: u64| Link { t: SimTime(ms * 1_000_000), anchor: [0.0, 0.0], tag: [1.0, 1.0], arrived: true };
        track.links = vec![link(1000), link(1050)];
        assert!(!track.expire_links(SimTime(1_099_999_999)), "both are younger than 0.1 s");
        assert!(track.expire_links(SimTime(1_100_000_000)), "the first is 0.1 s old");
        assert_eq!(track.links, vec![link(1050)]);
        assert!(track.expire_links(SimTime(1_150_000_000)) && track.links.is_empty());
        assert!(!track.expire_links(SimTime(2_000_000_000)), "nothing left to expire");
    }

    #[test]
    fn guarantee_radius_must_be_positive_and_finite() {
        let sink = |l: f64| {
            let (rec, _storage) = builder().memory().expect("memory stream");
            RerunSink::from_stream(rec, Target::Memory).with_guarantee_radius(l).guarantee_radius_m
        };
        assert_eq!(sink(0.2), Some(0.2));
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            assert_eq!(sink(bad), None, "lambda {bad}");
        }
    }

    #[test]
    fn trail_ignores_standing_still_and_stays_bounded() {
        let mut trail = Trail::default();
        for _ in 0..100 {
            trail.push([1.0, 1.0]);
        }
        assert_eq!(trail.points.len(), 1, "a robot standing still adds no points");
        for k in 0..10 * PATH_MAX_POINTS {
            trail.push([1.0 + 0.05 * k as f32, 1.0]);
        }
        assert!(trail.points.len() <= PATH_MAX_POINTS, "{}", trail.points.len());
        assert_eq!(trail.points[0], [1.0, 1.0], "the start survives thinning");
        let end = [1.0 + 0.05 * (10 * PATH_MAX_POINTS - 1) as f32, 1.0];
        assert_eq!(trail.strip().last(), Some(&end), "the strip reaches the robot");
    }

    #[test]
    fn finds_only_executable_files_on_a_path() {
        use std::os::unix::fs::PermissionsExt as _;
        let a = tempfile::tempdir().expect("tempdir");
        let b = tempfile::tempdir().expect("tempdir");
        let plain = a.path().join("rerun");
        std::fs::write(&plain, b"").expect("write");
        let exe = b.path().join("rerun");
        std::fs::write(&exe, b"").expect("write");
        std::fs::set_permissions(&exe, std::fs::Permissions::from_mode(0o755)).expect("chmod");
        let path = std::env::join_paths([a.path(), b.path()]).expect("join");
        assert_eq!(find_executable_in(&path, "rerun"), Some(exe));
        let only_a = std::env::join_paths([a.path()]).expect("join");
        assert_eq!(find_executable_in(&only_a, "rerun"), None, "a non-executable file is no viewer");
    }
}
