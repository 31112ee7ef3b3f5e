//! The experiments shipped with locus (`experiments/*.ron`), embedded in the binary so
//! `locus list` and `locus run <name>` work from anywhere.

/// `(file name, RON source)` of every shipped experiment.
pub const SHIPPED: &[(&str, &str)] = &[
    ("quickstart.ron", include_str!("../quickstart.ron")),
    ("uwb_straight.ron", include_str!("../uwb_straight.ron")),
    ("uwb_sensitivity.ron", include_str!("../uwb_sensitivity.ron")),
    ("uwb_warehouse.ron", include_str!("../uwb_warehouse.ron")),
    ("uwb_faults.ron", include_str!("../uwb_faults.ron")),
    ("uwb_vs_eigen.ron", include_str!("../uwb_vs_eigen.ron")),
    ("uwb_fleet.ron", include_str!("../uwb_fleet.ron")),
    ("uwb_depot.ron", include_str!("../uwb_depot.ron")),
    ("placement_corridor.ron", include_str!("../placement_corridor.ron")),
    ("placement_floor.ron", include_str!("../placement_floor.ron")),
    ("placement_floor_rgbd.ron", include_str!("../placement_floor_rgbd.ron")),
    ("placement_floor_thesis.ron", include_str!("../placement_floor_thesis.ron")),
    ("placement_floor_rgbd_thesis.ron", include_str!("../placement_floor_rgbd_thesis.ron")),
    ("placement_ewap.ron", include_str!("../placement_ewap.ron")),
    ("placement_ewap_r8.ron", include_str!("../placement_ewap_r8.ron")),
    ("placement_depot.ron", include_str!("../placement_depot.ron")),
    ("authority_reading.ron", include_str!("../authority_reading.ron")),
    ("authority_floor.ron", include_str!("../authority_floor.ron")),
    ("authority_landmarks.ron", include_str!("../authority_landmarks.ron")),
    ("rfid_observability.ron", include_str!("../rfid_observability.ron")),
    ("rfid_corridor.ron", include_str!("../rfid_corridor.ron")),
    ("rfid_maps.ron", include_str!("../rfid_maps.ron")),
];

/// The source of a shipped experiment by name (`quickstart` or `quickstart.ron`).
pub fn find(name: &str) -> Option<(&'static str, &'static str)> {
    let want = name.strip_suffix(".ron").unwrap_or(name);
    SHIPPED.iter().copied().find(|(file, _)| file.strip_suffix(".ron") == Some(want))
}
