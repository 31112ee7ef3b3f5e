//! End-to-end tests of the `locus` binary's Rerun outputs: `--rrd FILE` writes a recording
//! (of UWB ranging too), `--rerun` without any viewer fails fast and says which viewer to
//! install.
#![cfg(feature = "rerun")]

use std::collections::{BTreeMap, BTreeSet};
use std::net::{Ipv4Addr, SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Rerun's `.rrd` file magic: `re_log_encoding::rrd::RRD_FOURCC` (0.36), the first four bytes
/// of the stream header.
const RRD_FOURCC: &[u8; 4] = b"RRF2";

/// The viewer version `locus` must point users to (the pinned SDK version).
const VIEWER_PIN: &str = "rerun-sdk==0.36.3";

/// Where the Rerun SDK looks for a running viewer (`rerun::DEFAULT_SERVER_PORT`).
const VIEWER_PORT: u16 = 9876;

/// A `locus` command run from the workspace root, where `experiments/` lives.
fn locus() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_locus"));
    cmd.current_dir(env!("CARGO_MANIFEST_DIR")).stdin(Stdio::null());
    cmd
}

/// Runs `cmd`, killing it if it has not ended within `limit` (a hang is a failure, not a
/// stuck test run).
fn run_with_limit(mut cmd: Command, limit: Duration) -> Output {
    let mut child = cmd.stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().expect("locus starts");
    let started = Instant::now();
    loop {
        if child.try_wait().expect("wait for locus").is_some() {
            return child.wait_with_output().expect("collect locus output");
        }
        if started.elapsed() > limit {
            let _ = child.kill();
            let out = child.wait_with_output().expect("collect locus output");
            panic!("locus still running after {limit:?} (killed); stderr:\n{}", String::from_utf8_lossy(&out.stderr));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn quick_run_writes_a_rerun_recording() {
    let dir = tempfile::tempdir().expect("temp dir");
    let rrd = dir.path().join("q.rrd");
    let mut cmd = locus();
    cmd.args(["run", "experiments/quickstart.ron", "--quick", "--rrd"])
        .arg(&rrd)
        .arg("--out")
        .arg(dir.path().join("out"));
    // Generous: a quick run takes seconds; this only turns a hang into a failure.
    let out = run_with_limit(cmd, Duration::from_secs(300));
    assert!(out.status.success(), "locus run --rrd failed ({}):\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    let bytes = std::fs::read(&rrd).expect("the .rrd exists after the run");
    assert_eq!(&bytes[..4], RRD_FOURCC, "starts with Rerun's file magic");
    // Stream header, store info and footer of an empty recording take well under 4 KiB;
    // the static world, the viewer layout and the samples of a run take more.
    assert!(bytes.len() > 4096, "recording of {} bytes is too small to hold a run", bytes.len());
    let leftovers: Vec<PathBuf> = std::fs::read_dir(dir.path())
        .expect("list temp dir")
        .map(|e| e.expect("dir entry").path())
        .filter(|p| p.to_string_lossy().contains(".partial"))
        .collect();
    assert!(leftovers.is_empty(), "temporary recording files left behind: {leftovers:?}");
}

/// What a recording holds per entity path: component names, temporal rows, and every f64
/// value of its `Scalars:scalars` column.
#[derive(Default, Debug)]
struct EntityContents {
    components: BTreeSet<String>,
    temporal_rows: usize,
    scalars: Vec<f64>,
}

/// Decodes an `.rrd` file (with the SDK's own decoder) into its entities.
fn read_recording(path: &Path) -> BTreeMap<String, EntityContents> {
    use rerun::external::re_log_encoding::DecoderApp;
    use rerun::log::{Chunk, LogMsg};
    let file = std::fs::File::open(path).expect("open the .rrd");
    let scalars = rerun::archetypes::Scalars::descriptor_scalars().component;
    let mut out: BTreeMap<String, EntityContents> = BTreeMap::new();
    for msg in DecoderApp::decode_lazy(std::io::BufReader::new(file)) {
        let LogMsg::ArrowMsg(store, arrow) = msg.expect("a decodable message") else {
            continue;
        };
        if store.kind() != rerun::StoreKind::Recording {
            continue; // the blueprint
        }
        let chunk = Chunk::from_arrow_msg(&arrow).expect("a decodable chunk");
        let entry = out.entry(chunk.entity_path().to_string()).or_default();
        entry.components.extend(chunk.component_descriptors().map(|d| d.component.to_string()));
        if !chunk.is_static() {
            entry.temporal_rows += chunk.num_rows();
        }
        for values in chunk.iter_slices::<f64>(scalars) {
            entry.scalars.extend_from_slice(values);
        }
    }
    out
}

#[test]
fn uwb_recording_shows_ranging_links_and_the_guarantee_probability() {
    let dir = tempfile::tempdir().expect("temp dir");
    let rrd = dir.path().join("x.rrd");
    let mut cmd = locus();
    cmd.args(["run", "experiments/uwb_straight.ron", "--quick", "--runs", "1", "--rrd"])
        .arg(&rrd)
        .arg("--out")
        .arg(dir.path().join("out"));
    // Generous: one 20 s run of two robots takes seconds; this only turns a hang into a failure.
    let out = run_with_limit(cmd, Duration::from_secs(300));
    assert!(out.status.success(), "locus run --rrd failed ({}):\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    let rec = read_recording(&rrd);
    let get = |entity: &str| {
        rec.get(entity).unwrap_or_else(|| panic!("the recording lacks {entity}; it has {:?}", rec.keys()))
    };
    // The tracking study records its policies side by side as robots `<policy>_<robot>`.
    for robot in ["guarantee_r", "periodic_0_2hz_r"] {
        let links = get(&format!("/world/robots/{robot}/uwb/links"));
        assert!(links.components.contains("LineStrips2D:strips"), "{robot}: {:?}", links.components);
        // Both policies range within 20 s (the periodic one every 5 s), and every flash of
        // links is followed by a clear: at least two logs.
        assert!(links.temporal_rows >= 2, "{robot}: {} link logs", links.temporal_rows);

        let samples = get(&format!("/world/robots/{robot}/true_pose")).temporal_rows;
        let p = get(&format!("/plots/{robot}/ukf/guarantee_probability"));
        assert_eq!(p.temporal_rows, samples, "{robot}: one probability per log sample");
        assert!(p.scalars.iter().all(|v| (0.0..=1.0).contains(v)), "{robot}: a probability outside [0, 1]");
        // The robot starts with sigma 0.1 m per axis: Pr[||e|| < 0.2 m] = 1 - exp(-2) ~ 0.86
        // for a circular Gaussian, well above 0.5 and below 0.99.
        let first = p.scalars.first().copied().expect("a first probability");
        assert!((0.5..0.99).contains(&first), "{robot}: Pr at t = 0 is {first}");

        let fused = get(&format!("/plots/{robot}/uwb/ranges_fused"));
        assert!(fused.temporal_rows >= 1, "{robot}: no ranging round recorded");
        // Five anchors in the arena: a round fuses at most five ranges.
        assert!(fused.scalars.iter().all(|n| (0.0..=5.0).contains(n)), "{robot}: {:?}", fused.scalars);
    }
}

/// `PATH` without the directories holding a `rerun` executable.
fn path_without_rerun() -> std::ffi::OsString {
    let path = std::env::var_os("PATH").unwrap_or_default();
    let kept: Vec<PathBuf> = std::env::split_paths(&path)
        .filter(|dir| !Path::new(dir).join(format!("rerun{}", std::env::consts::EXE_SUFFIX)).exists())
        .collect();
    std::env::join_paths(kept).expect("PATH entries re-join")
}

#[test]
fn live_viewing_without_a_viewer_fails_fast_with_install_advice() {
    let addr = SocketAddr::from((Ipv4Addr::LOCALHOST, VIEWER_PORT));
    if TcpStream::connect_timeout(&addr, Duration::from_millis(300)).is_ok() {
        // A viewer (or something) listens on this machine: `--rerun` would rightly use it,
        // so the no-viewer path cannot be exercised here.
        eprintln!("skipped: something listens at {addr}; close the Rerun viewer to run this test");
        return;
    }
    let dir = tempfile::tempdir().expect("temp dir");
    let mut cmd = locus();
    cmd.args(["run", "experiments/quickstart.ron", "--quick", "--rerun", "--out"])
        .arg(dir.path().join("out"))
        .env("PATH", path_without_rerun());
    // The failure must come before any simulation work, well within this bound; the bound
    // only keeps a hanging connection attempt from stalling the suite.
    let out = run_with_limit(cmd, Duration::from_secs(60));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "--rerun without a viewer must fail; stderr:\n{stderr}");
    assert!(stderr.contains(VIEWER_PIN), "the error names the viewer to install; stderr:\n{stderr}");
}
