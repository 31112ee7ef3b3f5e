//! UWB model against the datasheet-derived figures of sensor-facts.md and Monte Carlo statistics.

use locus_sensors::{DataRate, EnergyModel, Exchange, FrameKind, Phy, Prf, RangeErrorModel, TwrScheme};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// 1 UWB microsecond (DW1000 delayed-TX unit), ns.
const UUS_NS: f64 = 512.0 / 499.2 * 1000.0;

fn phy(data_rate: DataRate, prf: Prf, preamble_symbols: u32) -> Phy {
    Phy { data_rate, prf, preamble_symbols }
}

/// Each case: (phy, bytes, sensor-facts figure in us, hand sum of the table's components in ns).
/// The figures are printed to 3 significant digits, so the model must lie within half a unit of
/// the last digit (0.5 us for "178 us", 5 us for "2.46 ms"): 3248.7 us vs "3.25 ms" is 1.3 us off,
/// so "1 us of the printed figure" cannot hold there. The hand sums pin every case to 1 us.
#[test]
fn airtimes_match_sensor_facts() {
    let fast = phy(DataRate::Mbps6_8, Prf::Mhz64, 128);
    let slow = phy(DataRate::Kbps110, Prf::Mhz64, 1024);
    let cases = [
        (fast.clone(), 12, 178.0, 0.5, 178_397.0),
        (fast.clone(), 20, 187.0, 0.5, 186_603.0),
        (fast, 24, 191.0, 0.5, 190_705.0),
        (slow.clone(), 12, 2460.0, 5.0, 2_461_025.0),
        (slow, 24, 3250.0, 5.0, 3_248_718.0),
        (phy(DataRate::Mbps6_8, Prf::Mhz16, 128), 12, 175.0, 0.5, 175_128.0),
    ];
    for (phy, bytes, figure_us, half_digit_us, hand_ns) in cases {
        let t = phy.airtime_ns(bytes) as f64;
        assert!((t * 1e-3 - figure_us).abs() <= half_digit_us, "{phy:?} {bytes} B: {t} ns vs {figure_us} us");
        assert!((t - hand_ns).abs() <= 1000.0, "{phy:?} {bytes} B: {t} ns vs hand sum {hand_ns} ns");
    }
    // 850 kbit/s sits in between and the longer preamble costs exactly 128 more symbols.
    let mid = phy(DataRate::Kbps850, Prf::Mhz64, 128).airtime_ns(12);
    assert!(mid > 178_397 && mid < 2_461_025);
    let longer = phy(DataRate::Mbps6_8, Prf::Mhz64, 256).airtime_ns(12) - Phy::default().airtime_ns(12);
    assert!(longer.abs_diff(130_256) <= 1, "128 x 1017.628 ns, got {longer}");
}

#[test]
fn ss_twr_example_exchange() {
    let reply_ns = (330.0 * UUS_NS).round() as u64; // 338461.5 ns
    let ex = Exchange::new(&Phy::default(), TwrScheme::SsTwr, reply_ns).unwrap();
    assert_eq!(ex.frames.len(), 2);
    assert_eq!((ex.frames[0].kind, ex.frames[0].from_tag, ex.frames[0].payload_bytes), (FrameKind::Poll, true, 12));
    assert_eq!(
        (ex.frames[1].kind, ex.frames[1].from_tag, ex.frames[1].start_offset_ns),
        (FrameKind::Response, false, reply_ns)
    );
    // 338462 + 186603 ns; "~0.53 ms" is printed to 2 digits, hence +-5 us.
    assert_eq!(ex.duration_ns, reply_ns + ex.frames[1].airtime_ns);
    assert!((ex.duration_ns as f64 * 1e-6 - 0.53).abs() <= 0.005, "{}", ex.duration_ns);
    assert_eq!(ex.tag_listen_ns(), ex.duration_ns - ex.frames[0].airtime_ns);
    assert_eq!(ex.anchor_listen_ns(), 0);
    assert_eq!(ex.tag_tx_ns(), ex.frames[0].airtime_ns);
    assert_eq!(ex.anchor_tx_ns(), ex.frames[1].airtime_ns);
}

#[test]
fn ds_twr_has_three_frames() {
    let phy = phy(DataRate::Kbps110, Prf::Mhz64, 1024);
    let reply_ns = (3100.0 * UUS_NS).round() as u64;
    let ex = Exchange::new(&phy, TwrScheme::DsTwr, reply_ns).unwrap();
    let kinds: Vec<_> = ex.frames.iter().map(|f| (f.kind, f.from_tag, f.payload_bytes)).collect();
    assert_eq!(kinds, [(FrameKind::Poll, true, 12), (FrameKind::Response, false, 15), (FrameKind::Final, true, 24)]);
    assert_eq!(ex.frames[2].start_offset_ns, 2 * reply_ns);
    assert_eq!(ex.duration_ns, 2 * reply_ns + ex.frames[2].airtime_ns);
    let [poll, resp, fin] = [&ex.frames[0], &ex.frames[1], &ex.frames[2]];
    assert_eq!(ex.tag_listen_ns(), resp.start_offset_ns + resp.airtime_ns - poll.airtime_ns);
    assert_eq!(ex.anchor_listen_ns(), ex.duration_ns - (resp.start_offset_ns + resp.airtime_ns));
    assert_eq!(ex.tag_tx_ns(), poll.airtime_ns + fin.airtime_ns);
    assert_eq!(ex.anchor_tx_ns(), resp.airtime_ns);
}

#[test]
fn reply_shorter_than_the_frame_it_answers_is_an_error() {
    let phy = Phy::default();
    let poll_ns = phy.airtime_ns(12);
    let e = Exchange::new(&phy, TwrScheme::SsTwr, poll_ns).unwrap_err();
    assert_eq!(e.field, "reply_delay_us");
    assert!(e.message.contains("178.397") && e.message.contains("us"), "{e}");
    assert!(Exchange::new(&phy, TwrScheme::SsTwr, poll_ns + 1).is_ok());
    // DS-TWR: the final answers the (longer) 15-byte response, which is the binding limit.
    let e = Exchange::new(&phy, TwrScheme::DsTwr, poll_ns + 1).unwrap_err();
    assert!(e.message.contains("Response"), "{e}");
    let bad = Phy { preamble_symbols: 3, ..phy };
    assert_eq!(Exchange::new(&bad, TwrScheme::SsTwr, 1_000_000).unwrap_err().field, "preamble_symbols");
}

#[test]
fn clock_drift_errors() {
    let m = RangeErrorModel::default();
    // 0.5 * 1e-6 * 1e-3 s * c = 0.1499 m, to 1e-3 relative (the exact form differs by 1e-6).
    let ss = m.drift_error_m(TwrScheme::SsTwr, 1_000_000, 1.0, 0.0, 0.0);
    assert!((ss / (0.5e-9 * 299_792_458.0) - 1.0).abs() < 1e-3, "{ss}");
    let ss_rev = m.drift_error_m(TwrScheme::SsTwr, 1_000_000, 0.0, 1.0, 0.0);
    assert!((ss_rev + ss).abs() < 1e-3 * ss);
    // DS-TWR, 10 m, 20 ppm each, 1 ms replies: ~ 10 m * 20e-6 = 0.2 mm; the tau/D ~ 3e-5 terms
    // and the second-order ppm terms stay far below 1 %.
    let ds = m.drift_error_m(TwrScheme::DsTwr, 1_000_000, 20.0, 20.0, 10.0);
    assert!(ds.abs() < 1e-3);
    assert!((ds / 2e-4 - 1.0).abs() < 1e-2, "{ds}");
    assert!(m.drift_error_m(TwrScheme::DsTwr, 1_000_000, 0.0, 0.0, 10.0).abs() < 1e-12);
}

/// Mean and (unbiased) variance of 20 000 draws.
fn stats(model: &RangeErrorModel, range_m: f64, los: bool, seed: u64) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = 20_000;
    let xs: Vec<f64> =
        (0..n).map(|_| model.sample(TwrScheme::SsTwr, 338_462, 0.0, 0.0, range_m, los, &mut rng)).collect();
    let mean = xs.iter().sum::<f64>() / n as f64;
    (mean, xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1) as f64)
}

#[test]
fn sample_statistics() {
    let m = RangeErrorModel::default();
    // LOS, sigma^2 = 0.01: 4-sigma bounds are 4 sigma / sqrt(N) = 2.83e-3 m on the mean and
    // 4 sigma^2 sqrt(2 / (N - 1)) = 4.0e-4 m^2 on the variance.
    let (mean, var) = stats(&m, 5.0, true, 1);
    assert!((mean - 5.0).abs() < 2.83e-3, "{mean}");
    assert!((var - 0.01).abs() < 4.0e-4, "{var}");
    // NLOS: mean 5.3, variance 0.02 -> bounds 4.0e-3 m and 8.0e-4 m^2.
    let (mean, var) = stats(&m, 5.0, false, 2);
    assert!((mean - 5.3).abs() < 4.0e-3, "{mean}");
    assert!((var - 0.02).abs() < 8.0e-4, "{var}");
}

#[test]
fn sample_adds_drift_and_clamps_at_zero() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let exact = RangeErrorModel { variance_m2: 0.0, ..Default::default() };
    let drift = exact.drift_error_m(TwrScheme::SsTwr, 1_000_000, 5.0, -5.0, 4.0);
    let r = exact.sample(TwrScheme::SsTwr, 1_000_000, 5.0, -5.0, 4.0, true, &mut rng);
    assert!((r - 4.0 - drift).abs() < 1e-12 && drift > 1.0, "{r} {drift}");
    // 1 cm true range with 10 cm noise: Phi(-0.1) = 46.0 % of raw draws are negative and must read
    // 0: 920 of 2000 expected, binomial sd 22.3, so 4 sd gives [831, 1009].
    let m = RangeErrorModel::default();
    let xs: Vec<f64> = (0..2000).map(|_| m.sample(TwrScheme::SsTwr, 0, 0.0, 0.0, 0.01, true, &mut rng)).collect();
    assert!(xs.iter().all(|&x| x >= 0.0));
    let zeros = xs.iter().filter(|&&x| x == 0.0).count();
    assert!((831..=1009).contains(&zeros), "{zeros}");
}

#[test]
fn energy_is_current_times_voltage_times_time() {
    let e = EnergyModel::default();
    let ns = 186_603;
    assert!((e.tx_energy_j(ns) - 0.059 * 3.3 * 186_603e-9).abs() < 1e-12);
    assert!((e.rx_energy_j(ns) - 0.196 * 3.3 * 186_603e-9).abs() < 1e-12);
    assert_eq!(e.rx_energy_j(0), 0.0);
}
