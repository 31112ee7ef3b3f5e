//! Integration tests of the SVG figures: every plot kind renders, output is byte-identical
//! across renders, edge-case data never panics and never leaks NaN into the markup, and the
//! statistics behind box plots and CDFs are right on known data.
//!
//! Set `LOCUS_PLOT_DUMP=/some/dir` to also write every figure there for inspection.

use locus_experiments::plot::{
    Band, BoxPlot, BoxStats, CdfPlot, Ellipse, EllipseExtent, HLine, Histogram, LinePlot, LineStyle, MapPlot, Marker,
    PlotError, Rendered, Series, SeriesKind, VLine, Whiskers, cdf_points, quantile_sorted, render_box, render_cdf,
    render_histogram, render_line, render_map,
};
use proptest::prelude::*;

/// Deterministic pseudo-random numbers (xorshift64*), so the figures are reproducible
/// without a dependency.
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d);
        ((v >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }

    /// Standard normal by Box-Muller.
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform(), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// Check that tags are balanced and that no geometry attribute holds NaN or infinity.
fn assert_well_formed(svg: &str) {
    assert!(svg.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\""));
    assert!(svg.ends_with("</svg>\n"));
    let mut stack: Vec<String> = Vec::new();
    let mut rest = svg;
    while let Some(start) = rest.find('<') {
        rest = &rest[start..];
        if rest.starts_with("<!--") {
            let end = rest.find("-->").expect("unterminated comment");
            rest = &rest[end + 3..];
            continue;
        }
        let end = rest.find('>').expect("unterminated tag");
        let tag = &rest[1..end];
        rest = &rest[end + 1..];
        if let Some(name) = tag.strip_prefix('/') {
            let open = stack.pop().expect("closing tag without opening tag");
            assert_eq!(open, name, "mismatched tags");
        } else {
            let name: String = tag.chars().take_while(|c| !c.is_whitespace() && *c != '/').collect();
            for attr in [
                " x=",
                " y=",
                " x1=",
                " y1=",
                " x2=",
                " y2=",
                " cx=",
                " cy=",
                " r=",
                " width=",
                " height=",
                " d=",
                " transform=",
            ] {
                let mut t = tag;
                while let Some(i) = t.find(attr) {
                    let v = &t[i + attr.len() + 1..];
                    let v = &v[..v.find('"').expect("unterminated attribute")];
                    assert!(!v.contains("NaN") && !v.contains("inf"), "non-finite number in {attr}{v}");
                    t = &t[i + attr.len()..];
                }
            }
            if !tag.ends_with('/') {
                stack.push(name);
            }
        }
    }
    assert!(stack.is_empty(), "unclosed tags: {stack:?}");
}

/// Render twice, check determinism and well-formedness, optionally dump.
fn check(name: &str, render: impl Fn() -> Result<Rendered, PlotError>) -> Rendered {
    let a = render().expect("figure renders");
    let b = render().expect("figure renders");
    assert_eq!(a.svg, b.svg, "{name}: output differs between renders");
    assert_eq!(a.notes, b.notes);
    assert_well_formed(&a.svg);
    if let Ok(dir) = std::env::var("LOCUS_PLOT_DUMP") {
        // Plain write: a debugging aid, not an output the tool ships.
        std::fs::create_dir_all(&dir).expect("dump dir");
        std::fs::write(format!("{dir}/{name}.svg"), &a.svg).expect("dump file");
    }
    a
}

fn error_vs_time() -> LinePlot {
    let mut rng = Rng(7);
    let t: Vec<f64> = (0..600).map(|i| f64::from(i) * 0.1).collect();
    let mut series = Vec::new();
    let mut bands = Vec::new();
    for (k, name) in ["EKF", "UKF", "NBE (dead reckoning + reset)"].iter().enumerate() {
        let growth = 0.01 * (k as f64 + 1.0);
        let sigma: Vec<f64> = t.iter().map(|t| 0.05 + growth * (t % 20.0)).collect();
        let err: Vec<(f64, f64)> = t.iter().zip(&sigma).map(|(t, s)| (*t, (s * rng.normal()).abs())).collect();
        series.push(Series::line(*name, err));
        if k == 0 {
            bands.push(Band {
                label: "EKF predicted 1-sigma".into(),
                points: t.iter().zip(&sigma).map(|(t, s)| (*t, 0.0, *s)).collect(),
            });
        }
    }
    LinePlot {
        title: "Position error against time".into(),
        x_label: "time (s)".into(),
        y_label: "position error (m)".into(),
        series,
        bands,
        hlines: vec![HLine { y: 0.5, label: "accuracy bound xi".into() }],
        ..LinePlot::default()
    }
}

fn nees() -> LinePlot {
    let mut rng = Rng(11);
    let pts: Vec<(f64, f64)> = (0..200)
        .map(|i| {
            let mean: f64 = (0..3).map(|_| rng.normal().powi(2)).sum();
            (f64::from(i) * 0.5, mean)
        })
        .collect();
    LinePlot {
        title: "Mean NEES over 50 runs".into(),
        x_label: "time (s)".into(),
        y_label: "NEES".into(),
        series: vec![Series::line("mean NEES", pts)],
        hlines: vec![
            HLine { y: 2.36, label: "95% chi-square interval".into() },
            HLine { y: 3.72, label: "95% chi-square interval".into() },
            HLine { y: 3.0, label: "expected (3 dof)".into() },
        ],
        ..LinePlot::default()
    }
}

fn cdf() -> CdfPlot {
    let mut rng = Rng(3);
    let a: Vec<f64> = (0..500).map(|_| (0.12 * rng.normal()).abs() + 0.02).collect();
    let b: Vec<f64> = (0..500).map(|_| (0.2 * rng.normal()).abs()).collect();
    CdfPlot {
        title: "Distribution of the position error".into(),
        x_label: "position error (m)".into(),
        y_label: "Pr[ ||e|| < x ]".into(),
        samples: vec![("guarantee trigger".into(), a), ("periodic 1 Hz".into(), b)],
        vlines: vec![VLine { x: 0.3, label: "lambda = 0.3 m".into() }],
        hlines: vec![HLine { y: 0.9, label: "psi = 0.9".into() }],
        ..CdfPlot::default()
    }
}

fn fig_4_5() -> BoxPlot {
    let mut rng = Rng(5);
    let pct = [5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0];
    BoxPlot {
        title: "Random placement against greedy".into(),
        x_label: "landmarks placed (% of candidates)".into(),
        y_label: "paths meeting xi (%)".into(),
        groups: pct
            .iter()
            .map(|p| {
                let s: Vec<f64> = (0..50).map(|_| (40.0 + 1.7 * p + 8.0 * rng.normal()).clamp(0.0, 100.0)).collect();
                (format!("{p}%"), s)
            })
            .collect(),
        group_x: Some(pct.to_vec()),
        whiskers: Whiskers::MinMax,
        vline: Some((5.5, "greedy (5.5 %)".into())),
        ..BoxPlot::default()
    }
}

fn histogram() -> Histogram {
    let mut rng = Rng(9);
    Histogram {
        title: "Trigger pseudo-frequency".into(),
        x_label: "pseudo-frequency (Hz)".into(),
        samples: (0..2000).map(|_| (2.0 + 0.6 * rng.normal()).max(0.0)).collect(),
        bins: 30,
        ..Histogram::default()
    }
}

fn fig_4_11() -> MapPlot {
    let mut rng = Rng(13);
    let nbe: Vec<[f64; 2]> = (0..180).map(|_| [0.25 * rng.normal(), 0.18 * rng.normal()]).collect();
    let ekf: Vec<[f64; 2]> = (0..180).map(|_| [0.12 * rng.normal(), 0.1 * rng.normal()]).collect();
    MapPlot {
        title: "Position errors before landmark detection".into(),
        x_label: "e_x (m)".into(),
        y_label: "e_y (m)".into(),
        point_sets: vec![("NBE".into(), nbe, Marker::Circle), ("EKF".into(), ekf, Marker::FilledCircle)],
        ellipses: vec![
            Ellipse {
                style: LineStyle::Dashed,
                ..Ellipse::sigma([0.0, 0.0], [[0.0625, 0.01], [0.01, 0.0324]], 1.0, "NBE")
            },
            Ellipse::sigma([0.0, 0.0], [[0.0144, 0.002], [0.002, 0.01]], 1.0, "EKF"),
        ],
        circles: vec![([0.0, 0.0], 0.8, "xi = 0.8 m".into())],
        ..MapPlot::default()
    }
}

fn world_map() -> MapPlot {
    let wall = |x0: f64, y0: f64, x1: f64, y1: f64| vec![[x0, y0], [x1, y0], [x1, y1], [x0, y1]];
    let path: Vec<[f64; 2]> = (0..=200)
        .map(|i| {
            let t = f64::from(i) / 200.0;
            [1.0 + 18.0 * t, 5.0 + 3.0 * (t * 6.0).sin()]
        })
        .collect();
    let back: Vec<[f64; 2]> = path.iter().rev().map(|p| [p[0], 10.0 - p[1]]).collect();
    MapPlot {
        title: "DISI corridor".into(),
        outlines: vec![
            wall(-0.2, -0.2, 20.2, 0.0),
            wall(-0.2, 10.0, 20.2, 10.2),
            wall(-0.2, 0.0, 0.0, 10.0),
            wall(20.0, 0.0, 20.2, 10.0),
            wall(8.0, 4.0, 12.0, 6.0),
        ],
        paths: vec![("expected paths".into(), path), ("expected paths".into(), back)],
        point_sets: vec![(
            "UWB anchors".into(),
            vec![[0.5, 0.5], [19.5, 0.5], [19.5, 9.5], [0.5, 9.5]],
            Marker::Triangle,
        )],
        ..MapPlot::default()
    }
}

#[test]
fn every_plot_kind_renders_deterministically() {
    let r = check("error_vs_time", || error_vs_time().render());
    assert!(r.svg.contains("Position error against time"));
    assert!(r.svg.contains("EKF predicted 1-sigma") && r.svg.contains("accuracy bound xi"));
    assert!(r.notes.is_empty(), "{:?}", r.notes);

    let r = check("nees", || nees().render());
    // Lower and upper chi-square bound share one legend row.
    assert_eq!(r.svg.matches(">95% chi-square interval</text>").count(), 1);

    let r = check("cdf", || cdf().render());
    assert!(r.svg.contains("lambda = 0.3 m") && r.svg.contains("psi = 0.9"));

    let r = check("fig_4_5_box", || fig_4_5().render());
    assert!(r.svg.contains("greedy (5.5 %)") && r.svg.contains(">35%</text>"));

    let r = check("histogram", || histogram().render());
    assert!(r.svg.contains(">count</text>"));

    let r = check("fig_4_11_map", || fig_4_11().render());
    // Point set and ellipse with the same label share one legend row.
    assert_eq!(r.svg.matches(">NBE</text>").count(), 1);
    assert!(r.svg.contains("stroke-dasharray"));

    check("world_map", || world_map().render());

    // The free functions return the same document.
    assert_eq!(render_line(&nees()).unwrap(), nees().render().unwrap().svg);
    assert_eq!(render_cdf(&cdf()).unwrap(), cdf().render().unwrap().svg);
    assert_eq!(render_box(&fig_4_5()).unwrap(), fig_4_5().render().unwrap().svg);
    assert_eq!(render_histogram(&histogram()).unwrap(), histogram().render().unwrap().svg);
    assert_eq!(render_map(&world_map()).unwrap(), world_map().render().unwrap().svg);
}

#[test]
fn log_axis_and_non_positive_values() {
    let mut p = error_vs_time();
    p.log_y = true;
    p.series.push(Series::points("zeros", vec![(1.0, 0.0), (2.0, -1.0), (3.0, 0.01)]));
    let r = check("error_vs_time_log", || p.render());
    assert!(r.notes.iter().any(|n| n.contains("2 non-positive values")), "{:?}", r.notes);
    assert!(r.svg.contains("non-positive"));
}

#[test]
fn empty_and_degenerate_data_render() {
    let empty_series = LinePlot {
        title: "empty".into(),
        series: vec![Series::line("nothing", vec![]), Series::step("nothing either", vec![])],
        ..LinePlot::default()
    };
    let r = check("edge_empty", || empty_series.render());
    assert!(r.svg.contains(">no data</text>"));
    check("edge_nothing", || LinePlot::default().render());

    let single = LinePlot { series: vec![Series::line("one", vec![(3.0, 4.0)])], ..LinePlot::default() };
    let r = check("edge_single", || single.render());
    // A lone point of a line series is drawn as a dot.
    assert!(r.svg.contains("<circle"));

    let flat = LinePlot {
        series: vec![
            Series::line("flat", vec![(1.0, 2.0), (1.0, 2.0), (1.0, 2.0)]),
            Series { kind: SeriesKind::Points, ..Series::line("zero", vec![(0.0, 0.0)]) },
        ],
        hlines: vec![HLine { y: 2.0, label: "same".into() }],
        ..LinePlot::default()
    };
    check("edge_flat", || flat.render());
    let mut flat_log = flat.clone();
    flat_log.log_y = true;
    check("edge_flat_log", || flat_log.render());

    check("edge_cdf_empty", || CdfPlot::default().render());
    let cdf_const = CdfPlot { samples: vec![("const".into(), vec![1.0; 10])], ..CdfPlot::default() };
    check("edge_cdf_const", || cdf_const.render());

    let boxes = BoxPlot {
        groups: vec![
            ("empty".into(), vec![]),
            ("single".into(), vec![1.0]),
            ("equal".into(), vec![2.0; 5]),
            ("nan".into(), vec![f64::NAN, f64::INFINITY]),
        ],
        whiskers: Whiskers::Tukey,
        ..BoxPlot::default()
    };
    let r = check("edge_box", || boxes.render());
    assert!(r.notes.iter().any(|n| n.contains("group 'empty' has no finite samples")));
    check("edge_box_none", || BoxPlot::default().render());

    check("edge_hist_empty", || Histogram::default().render());
    let hist_const = Histogram { samples: vec![5.0; 100], bins: 10, ..Histogram::default() };
    check("edge_hist_const", || hist_const.render());

    check("edge_map_empty", || MapPlot::default().render());
    let map_point = MapPlot {
        point_sets: vec![("p".into(), vec![[1.0, 1.0]], Marker::Cross)],
        paths: vec![("line".into(), vec![[0.0, 0.0], [0.0, 0.0]])],
        outlines: vec![vec![[0.0, 0.0], [1.0, 0.0]], vec![[2.0, 2.0]]],
        ellipses: vec![Ellipse::sigma([0.0, 0.0], [[0.0, 0.0], [0.0, 0.0]], 3.0, "zero cov")],
        circles: vec![([1.0, 1.0], 0.0, "zero radius".into())],
        ..MapPlot::default()
    };
    check("edge_map_point", || map_point.render());
}

#[test]
fn non_finite_values_are_skipped_and_noted() {
    let p = LinePlot {
        series: vec![
            Series::line("a", vec![(0.0, 1.0), (1.0, f64::NAN), (2.0, 2.0), (3.0, 3.0)]),
            Series::points("b", vec![(f64::INFINITY, 1.0), (1.0, 1.0)]),
        ],
        bands: vec![Band {
            label: "band".into(),
            points: vec![(0.0, 0.0, 1.0), (1.0, f64::NAN, 1.0), (2.0, 0.0, 1.0), (3.0, 0.0, 2.0)],
        }],
        hlines: vec![HLine { y: f64::NAN, label: "nan line".into() }],
        vlines: vec![VLine { x: f64::NEG_INFINITY, label: "inf line".into() }],
        ..LinePlot::default()
    };
    let r = check("edge_nan_line", || p.render());
    assert!(r.notes.iter().any(|n| n.contains("5 non-finite values")), "{:?}", r.notes);
    assert!(r.svg.contains("5 non-finite values (NaN/inf) not drawn"));

    let c =
        CdfPlot { samples: vec![("diverged".into(), vec![1.0, 2.0, f64::INFINITY, f64::NAN])], ..CdfPlot::default() };
    let r = check("edge_nan_cdf", || c.render());
    assert!(r.notes.iter().any(|n| n.contains("1 of 3 samples infinite")), "{:?}", r.notes);

    let h = Histogram { samples: vec![f64::NAN, 1.0, 2.0, f64::INFINITY], bins: 3, ..Histogram::default() };
    let r = check("edge_nan_hist", || h.render());
    assert!(r.notes.iter().any(|n| n.contains("2 non-finite")));

    let m = MapPlot {
        paths: vec![("p".into(), vec![[0.0, 0.0], [f64::NAN, 1.0], [1.0, 1.0], [2.0, 0.5]])],
        point_sets: vec![("s".into(), vec![[f64::INFINITY, 0.0], [0.5, 0.5]], Marker::Square)],
        ellipses: vec![
            Ellipse::sigma([f64::NAN, 0.0], [[1.0, 0.0], [0.0, 1.0]], 1.0, "nan centre"),
            Ellipse::sigma([0.0, 0.0], [[1.0, 3.0], [3.0, 1.0]], 1.0, "indefinite"),
        ],
        circles: vec![([0.0, 0.0], f64::NAN, "nan radius".into())],
        ..MapPlot::default()
    };
    let r = check("edge_nan_map", || m.render());
    assert!(r.notes.iter().any(|n| n.contains("4 non-finite")), "{:?}", r.notes);
    assert!(r.notes.iter().any(|n| n.contains("ellipse 'indefinite'")), "{:?}", r.notes);
}

#[test]
fn extreme_magnitudes_stay_finite() {
    let p = LinePlot {
        series: vec![
            Series::line("huge", vec![(-f64::MAX, f64::MAX), (f64::MAX, -f64::MAX)]),
            Series::points("tiny", vec![(1e-300, 1e-300), (2e-300, 3e-300)]),
        ],
        ..LinePlot::default()
    };
    check("edge_extreme", || p.render());
    let tiny = LinePlot {
        series: vec![Series::line("tiny", vec![(0.0, 1e-310), (1.0, 1e-310)])],
        log_y: true,
        ..LinePlot::default()
    };
    check("edge_tiny_log", || tiny.render());
    // Explicit ranges far from the data: everything clipped, nothing breaks.
    let off = LinePlot {
        series: vec![Series::line("far", vec![(0.0, 0.0), (1e200, 1e200)])],
        x_range: Some((5.0, 6.0)),
        y_range: Some((5.0, 6.0)),
        ..LinePlot::default()
    };
    check("edge_offscreen", || off.render());
}

#[test]
fn huge_point_counts_are_decimated_keeping_the_shape() {
    let n = 300_000;
    let mut rng = Rng(17);
    let pts: Vec<(f64, f64)> = (0..n)
        .map(|i| {
            let t = f64::from(i) * 1e-3;
            (t, (t * 0.1).sin() + 0.05 * rng.normal())
        })
        .collect();
    let p = LinePlot { series: vec![Series::line("long trace", pts)], y_range: None, ..LinePlot::default() };
    let r = check("huge_line", || p.render());
    assert!(r.notes.iter().any(|n| n.contains("polyline of 300000 points")), "{:?}", r.notes);
    let vertices = r.svg.matches('L').count();
    assert!(vertices < 20_000, "{vertices} vertices drawn");
    // 1 MB is ~50 bytes per drawn vertex for the bound above.
    assert!(r.svg.len() < 1_000_000, "{} bytes", r.svg.len());

    let cloud: Vec<[f64; 2]> = (0..100_000).map(|_| [rng.normal(), rng.normal()]).collect();
    let m = MapPlot { point_sets: vec![("errors".into(), cloud, Marker::FilledCircle)], ..MapPlot::default() };
    let r = check("huge_cloud", || m.render());
    let circles = r.svg.matches("<circle").count();
    assert!(circles < 100_000 && circles > 1_000, "{circles} markers drawn");
}

#[test]
fn quartiles_on_known_data() {
    // numpy.percentile(range(1, 12), [25, 50, 75]) = [3.5, 6, 8.5]
    let d: Vec<f64> = (1..=11).map(f64::from).collect();
    assert_eq!(quantile_sorted(&d, 0.25), Some(3.5));
    assert_eq!(quantile_sorted(&d, 0.5), Some(6.0));
    assert_eq!(quantile_sorted(&d, 0.75), Some(8.5));
    // numpy.percentile([2, 4, 4, 5, 7, 9], [25, 50, 75]) = [4, 4.5, 6.5]
    let b = BoxStats::compute(&[9.0, 4.0, 2.0, 7.0, 4.0, 5.0], Whiskers::MinMax).unwrap();
    assert_eq!((b.q1, b.median, b.q3), (4.0, 4.5, 6.5));
    assert_eq!((b.whisker_lo, b.whisker_hi), (2.0, 9.0));
    // Tukey: fences at 4 - 1.5 * 2.5 = 0.25 and 6.5 + 3.75 = 10.25.
    let t = BoxStats::compute(&[9.0, 4.0, 2.0, 7.0, 4.0, 5.0, 30.0, -10.0], Whiskers::Tukey).unwrap();
    assert_eq!(t.outliers, vec![-10.0, 30.0]);
    assert_eq!((t.whisker_lo, t.whisker_hi), (2.0, 9.0));
    let plot = fig_4_5();
    let stats = plot.stats();
    assert_eq!(stats.len(), 7);
    assert!(stats.iter().all(|s| { s.as_ref().is_some_and(|s| s.n == 50 && s.q1 <= s.median && s.median <= s.q3) }));
}

#[test]
fn cdf_points_on_known_data() {
    assert_eq!(
        cdf_points(&[0.5, 0.1, 0.3, 0.3, 0.9]),
        vec![(0.1, 0.0), (0.1, 0.2), (0.3, 0.6), (0.5, 0.8), (0.9, 1.0)]
    );
}

#[test]
fn configuration_errors_name_the_field() {
    let h = Histogram { bins: 0, ..Histogram::default() };
    let e = h.render().unwrap_err();
    assert!(e.to_string().contains("Histogram.bins = 0"), "{e}");

    let m = MapPlot {
        ellipses: vec![Ellipse {
            extent: EllipseExtent::Prob(1.5),
            ..Ellipse::sigma([0.0, 0.0], [[1.0, 0.0], [0.0, 1.0]], 1.0, "x")
        }],
        ..MapPlot::default()
    };
    let e = m.render().unwrap_err();
    assert!(e.to_string().contains("MapPlot.ellipses[0].extent"), "{e}");

    let p = LinePlot { size_px: (10, 10), ..LinePlot::default() };
    assert!(matches!(p.render(), Err(PlotError::InvalidSize { .. })));

    let b =
        BoxPlot { groups: vec![("a".into(), vec![1.0])], vline: Some((f64::NAN, "v".into())), ..BoxPlot::default() };
    assert!(b.render().unwrap_err().to_string().contains("BoxPlot.vline"));

    let h = Histogram { range: Some((1.0, f64::NAN)), ..Histogram::default() };
    assert!(h.render().unwrap_err().to_string().contains("Histogram.range"));
}

#[test]
fn crowded_figures_stay_readable() {
    // 40 series: the legend moves beside the plot and ends with "+N more".
    let many = LinePlot {
        title: "A deliberately very long title that would not fit into the figure width at all, not even close".into(),
        x_label: "time (s)".into(),
        y_label: "a long y-axis label with a unit that goes on and on (m)".into(),
        series: (0..40)
            .map(|k| {
                Series::line(
                    format!("estimator number {k} with an unusually long descriptive name"),
                    (0..50).map(|i| (f64::from(i), f64::from(i * k) * 1e4)).collect(),
                )
            })
            .collect(),
        ..LinePlot::default()
    };
    let r = check("crowded_legend", || many.render());
    assert!(r.svg.contains(" more</text>"));
    assert!(r.svg.contains("…"));
    // Categorical labels that collide are rotated.
    let boxes = BoxPlot {
        x_label: "configuration".into(),
        y_label: "error (m)".into(),
        groups: (0..12).map(|k| (format!("grid {k} m, with RGB-D"), vec![f64::from(k), f64::from(k) + 1.0])).collect(),
        ..BoxPlot::default()
    };
    let r = check("crowded_box", || boxes.render());
    assert!(r.svg.contains("rotate(-45"));
    // The smallest accepted size still renders.
    let small = LinePlot { size_px: (200, 150), ..error_vs_time() };
    check("small", || small.render());
    // A 70 x 4 m corridor: the figure height shrinks to the world, scale stays 1:1.
    let corridor = MapPlot {
        title: "Corridor 70 x 4 m".into(),
        outlines: vec![
            vec![[0.0, -0.2], [70.0, -0.2], [70.0, 0.0], [0.0, 0.0]],
            vec![[0.0, 4.0], [70.0, 4.0], [70.0, 4.2], [0.0, 4.2]],
        ],
        paths: vec![("path".into(), vec![[1.0, 1.0], [69.0, 3.0]])],
        point_sets: vec![(
            "landmarks".into(),
            (0..14).map(|i| [2.5 + 5.0 * f64::from(i), 2.0]).collect(),
            Marker::Square,
        )],
        ..MapPlot::default()
    };
    let r = check("corridor", || corridor.render());
    let height: u32 =
        r.svg.split("height=\"").nth(1).and_then(|s| s.split('"').next()).and_then(|s| s.parse().ok()).unwrap();
    assert!(height < 600, "corridor figure kept height {height}");
    let fixed = MapPlot { fit_height: false, ..corridor };
    assert!(fixed.render().unwrap().svg.contains("height=\"600\""));
}

#[test]
fn text_is_escaped() {
    let p = LinePlot {
        title: "a < b & c > \"d\"".into(),
        series: vec![Series::line("<script>", vec![(0.0, 0.0), (1.0, 1.0)])],
        ..LinePlot::default()
    };
    let r = check("escaped", || p.render());
    assert!(r.svg.contains("a &lt; b &amp; c &gt; &quot;d&quot;"));
    assert!(!r.svg.contains("<script>"));
}

fn value() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -1e3..1e3f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(0.0),
        1 => prop::num::f64::NORMAL,
    ]
}

proptest! {
    // Rendering is a few milliseconds per figure; 64 cases per kind keep the test fast
    // while covering NaN/inf/huge/constant mixes.
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn arbitrary_line_data_never_breaks(
        pts in prop::collection::vec((value(), value()), 0..40),
        log_y in any::<bool>(),
        kind in 0u8..3,
    ) {
        let kind = [SeriesKind::Line, SeriesKind::Points, SeriesKind::Step][kind as usize];
        let p = LinePlot {
            series: vec![Series { label: "s".into(), points: pts.clone(), kind }],
            bands: vec![Band { label: "b".into(), points: pts.iter().map(|p| (p.0, p.1, p.1 + 1.0)).collect() }],
            log_y,
            ..LinePlot::default()
        };
        let r = p.render().unwrap();
        assert_well_formed(&r.svg);
    }

    #[test]
    fn arbitrary_box_hist_map_data_never_breaks(
        xs in prop::collection::vec(value(), 0..40),
        ys in prop::collection::vec(value(), 0..40),
        bins in 1usize..50,
        cov in (value(), value(), value()),
    ) {
        let b = BoxPlot {
            groups: vec![("x".into(), xs.clone()), ("y".into(), ys.clone())],
            whiskers: Whiskers::Tukey,
            ..BoxPlot::default()
        };
        assert_well_formed(&b.render().unwrap().svg);
        let h = Histogram { samples: xs.clone(), bins, ..Histogram::default() };
        assert_well_formed(&h.render().unwrap().svg);
        let pts: Vec<[f64; 2]> = xs.iter().zip(&ys).map(|(x, y)| [*x, *y]).collect();
        let m = MapPlot {
            paths: vec![("p".into(), pts.clone())],
            point_sets: vec![("s".into(), pts.clone(), Marker::Plus)],
            outlines: vec![pts],
            ellipses: vec![Ellipse::prob([0.0, 0.0], [[cov.0, cov.1], [cov.1, cov.2]], 0.9, "e")],
            ..MapPlot::default()
        };
        assert_well_formed(&m.render().unwrap().svg);
    }
}
