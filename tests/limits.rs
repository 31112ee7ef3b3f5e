//! Physically plausible drives (issue 9): every shipped experiment, run with `--quick
//! --trace`, commands yaw rates within its bodies' limits, `|omega| <= max_angular_rate_radps`
//! and, between consecutive trace rows `dt` apart, `|d omega| <= max_angular_accel_radps2 *
//! dt`; and limits a body cannot have, or a drive its body cannot take, are located input
//! errors.
//!
//! The trace rows are log samples: where the log period is the control period (the placement
//! validation walks, 10 ms) every control step is checked; where it is a multiple of it (every
//! other shipped experiment) the change over several control steps is, against the same bound.
//! Tolerance: a relative 1e-9 on both bounds plus 1e-12 rad/s, for the rounding of
//! `accel * dt` and of the printed times; a command outside the limits by more is a failure.
//!
//! Experiments on a dataset (EWAP) are checked only where the dataset is (see
//! `common::missing_dataset`).

mod common;

use common::{assert_rejected, locus, missing_dataset, shipped_files, variant_of};
use locus_robots::{FriWalk, Unicycle};
use std::path::Path;

/// The source without `//` comments (outside strings), so a comment naming a body is no body.
fn strip_comments(source: &str) -> String {
    source
        .lines()
        .map(|line| {
            let mut in_string = false;
            let b = line.as_bytes();
            for i in 0..b.len() {
                match b[i] {
                    b'"' => in_string = !in_string,
                    b'/' if !in_string && b.get(i + 1) == Some(&b'/') => return &line[..i],
                    _ => {}
                }
            }
            line
        })
        .collect::<Vec<_>>()
        .join("\n")
}

/// The number written for `field` inside `body` (the text between a body's parentheses).
fn field_value(body: &str, field: &str) -> Option<f64> {
    let at = body.find(&format!("{field}:"))? + field.len() + 1;
    let rest = body[at..].trim_start();
    let end = rest.find(|c: char| c == ',' || c == ')' || c.is_whitespace()).unwrap_or(rest.len());
    Some(rest[..end].parse().unwrap_or_else(|e| panic!("{field}: {:?} is not a number: {e}", &rest[..end])))
}

/// `(max_angular_rate_radps, max_angular_accel_radps2)` of every body an experiment source
/// writes (`Unicycle(...)`, `FriWalk(...)`), with the bodies' defaults for omitted fields.
fn body_limits(source: &str) -> Vec<(f64, f64)> {
    let text = strip_comments(source);
    let mut out = Vec::new();
    for (kind, rate, accel) in [
        ("Unicycle(", Unicycle::DEFAULT_MAX_ANGULAR_RATE_RADPS, Unicycle::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2),
        ("FriWalk(", FriWalk::DEFAULT_MAX_ANGULAR_RATE_RADPS, FriWalk::DEFAULT_MAX_ANGULAR_ACCEL_RADPS2),
    ] {
        for (at, _) in text.match_indices(kind) {
            let open = at + kind.len();
            let mut depth = 1;
            let close = text[open..]
                .char_indices()
                .find(|&(_, c)| {
                    depth += match c {
                        '(' => 1,
                        ')' => -1,
                        _ => 0,
                    };
                    depth == 0
                })
                .map(|(i, _)| open + i)
                .expect("balanced parentheses");
            let body = &text[open..close];
            out.push((
                field_value(body, "max_angular_rate_radps").unwrap_or(rate),
                field_value(body, "max_angular_accel_radps2").unwrap_or(accel),
            ));
        }
    }
    out
}

/// `(rows checked, largest |omega| / rate, largest |d omega| / (accel dt))` of one trace, or
/// the first violation.
fn check_trace(path: &Path, rate: f64, accel: f64) -> Result<(usize, f64, f64), String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).ok_or(format!("no column {name}"));
    let (ct, cw) = (col("t_s")?, col("cmd_omega_radps")?);
    let (mut rows, mut worst_rate, mut worst_accel) = (0, 0.0f64, 0.0f64);
    let mut last: Option<(f64, f64)> = None;
    for (k, line) in lines.enumerate() {
        // The events column is last and may be quoted; the numbers before it are not.
        let fields: Vec<&str> = line.splitn(header.len(), ',').collect();
        let num = |c: usize| fields.get(c).and_then(|s| s.parse::<f64>().ok());
        let (Some(t), Some(w)) = (num(ct), num(cw)) else {
            return Err(format!("{}: row {}: unreadable t_s or cmd_omega_radps", path.display(), k + 2));
        };
        let at = format!("{}: row {} (t = {t} s)", path.display(), k + 2);
        if w.is_nan() || w.abs() > rate * (1.0 + 1e-9) + 1e-12 {
            return Err(format!("{at}: |omega| = {w} rad/s exceeds max_angular_rate_radps {rate}"));
        }
        worst_rate = worst_rate.max(w.abs() / rate);
        if let Some((t0, w0)) = last {
            let step = accel * (t - t0);
            if (w - w0).abs() > step * (1.0 + 1e-9) + 1e-12 {
                return Err(format!(
                    "{at}: omega changed by {} rad/s in {} s, more than max_angular_accel_radps2 {accel} allows ({step})",
                    w - w0,
                    t - t0
                ));
            }
            if step > 0.0 {
                worst_accel = worst_accel.max((w - w0).abs() / step);
            }
        }
        last = Some((t, w));
        rows += 1;
    }
    Ok((rows, worst_rate, worst_accel))
}

#[test]
fn every_shipped_experiments_commands_stay_within_its_bodies_turn_limits() {
    let root = Path::new(common::ROOT);
    let tmp = tempfile::tempdir().expect("temp dir");
    let mut checked = Vec::new();
    let mut failures = Vec::new();
    for file in shipped_files() {
        let source = std::fs::read_to_string(root.join("experiments").join(&file)).expect("read experiment");
        if let Some(reason) = missing_dataset(&source) {
            eprintln!("skipped experiments/{file}: {reason}");
            continue;
        }
        let limits = body_limits(&source);
        let Some(&(rate, accel)) = limits.first() else {
            eprintln!("experiments/{file}: no body, no commands to check");
            continue;
        };
        // A trace does not say which body its robot has: one set of limits per file.
        assert!(
            limits.iter().all(|l| *l == (rate, accel)),
            "experiments/{file} has bodies with different turn limits {limits:?}: this test cannot tell which \
             trace is whose; extend it"
        );
        let out = tmp.path().join(file.trim_end_matches(".ron"));
        let o = locus(&[
            "run",
            &format!("experiments/{file}"),
            "--quick",
            "--trace",
            "--out",
            out.to_str().expect("utf-8"),
        ]);
        assert!(o.status.success(), "experiments/{file}: {}", String::from_utf8_lossy(&o.stderr));
        let Ok(dir) = std::fs::read_dir(out.join("traces")) else {
            eprintln!("experiments/{file}: its study writes no traces");
            continue;
        };
        let mut traces: Vec<_> =
            dir.map(|e| e.expect("entry").path()).filter(|p| p.extension().is_some_and(|x| x == "csv")).collect();
        traces.sort();
        for t in traces {
            match check_trace(&t, rate, accel) {
                Ok((rows, wr, wa)) => {
                    assert!(rows >= 2, "{}: {rows} rows", t.display());
                    checked.push((file.clone(), rows, wr, wa));
                }
                Err(e) => failures.push(format!("experiments/{file}: {e}")),
            }
        }
    }
    assert!(failures.is_empty(), "commands outside the bodies' turn limits:\n  {}", failures.join("\n  "));
    // The check ran on the placement validation walk (10 ms rows: every control step) and on
    // experiments of both bodies.
    assert!(checked.iter().any(|c| c.0 == "placement_floor.ron"), "placement_floor's validation walk was checked");
    assert!(checked.iter().any(|c| c.0 == "quickstart.ron"), "a unicycle experiment was checked");
    let mut files: Vec<&String> = checked.iter().map(|c| &c.0).collect();
    files.dedup();
    for file in files {
        let of = checked.iter().filter(|c| &c.0 == file);
        let (n, rows) = of.clone().fold((0, 0), |(n, r), c| (n + 1, r + c.1));
        let wr = of.clone().map(|c| c.2).fold(0.0, f64::max);
        let wa = of.map(|c| c.3).fold(0.0, f64::max);
        eprintln!("{file}: {n} traces, {rows} rows, |omega| <= {wr:.3} x rate, |d omega| <= {wa:.3} x accel dt");
    }
}

#[test]
fn turn_limits_a_body_cannot_have_are_located_input_errors() {
    let (_d, file) = variant_of(
        "experiments/quickstart.ron",
        "k_left_sqrt_m: 0.004,",
        "k_left_sqrt_m: 0.004, max_angular_rate_radps: 0.0,",
    );
    assert_rejected(&file, &["bad.ron:", "robots[0].body.max_angular_rate_radps", "must be finite and > 0, got 0"]);
    let (_d, file) = variant_of(
        "experiments/placement_corridor.ron",
        "body: FriWalk(),",
        "body: FriWalk(max_angular_accel_radps2: -3.0),",
    );
    assert_rejected(&file, &["bad.ron:", "study.body.max_angular_accel_radps2", "got -3"]);
}

#[test]
fn an_open_loop_turn_beyond_the_body_is_a_located_input_error() {
    // 4 m/s on a 1.1 m lobe turns at 3.64 rad/s; the unicycle's default limit is 3 rad/s.
    let (_d, file) = variant_of(
        "experiments/quickstart.ron",
        "drive: FigureEight(lobe_radius_m: 1.1, speed_mps: 0.5),",
        "drive: FigureEight(lobe_radius_m: 1.1, speed_mps: 4.0),",
    );
    assert_rejected(&file, &["bad.ron:", "robots[0].drive", "turns at 3.636 rad/s", "max_angular_rate_radps 3"]);
}

#[test]
fn the_body_parser_reads_written_limits_and_defaults() {
    let src = "// FriWalk(max_angular_rate_radps: 9.0) in a comment is no body\n\
               body: FriWalk(sigma_v2_m2ps2: 0.09, max_angular_rate_radps: 1.2),\n\
               body: Unicycle(track_width_m: 0.4, max_angular_accel_radps2: 5.0)";
    assert_eq!(body_limits(src), vec![(3.0, 5.0), (1.2, 3.0)]);
}
