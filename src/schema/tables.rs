//! The names of the archive's tables, in one place (each is a file `schemas/<name>.toml`;
//! a test checks that every name here has its schema and every schema its name).

pub const SOURCES: &str = "sources";
pub const RUNS: &str = "runs";
pub const QUARANTINE: &str = "quarantine";
pub const SENSOR_READINGS: &str = "sensor_readings";
pub const SENSOR_ROLLUPS: &str = "sensor_rollups";
pub const PRESENCE: &str = "presence";
pub const OCCUPANCY: &str = "occupancy";
pub const POINTS: &str = "points";
pub const SCANS: &str = "scans";
pub const SCAN_IMAGES: &str = "scan_images";
pub const MARKER_FRAMES: &str = "marker_frames";
pub const MARKER_POINTS: &str = "marker_points";
pub const STEM_TRACKS: &str = "stem_tracks";
pub const GROWTH_EVENTS: &str = "growth_events";
pub const FORMATION_RUNS: &str = "formation_runs";
pub const CALIBRATION_RUNS: &str = "calibration_runs";
pub const GROWTH_METRICS: &str = "growth_metrics";
pub const HEIGHT_MAPS: &str = "height_maps";
pub const GROWTH_CHANGE: &str = "growth_change";
pub const SKELETONS: &str = "skeletons";
pub const SHOOTS: &str = "shoots";
pub const GROWTH_PLACEMENTS: &str = "growth_placements";

/// Every table, in the order `florarch schema` lists them.
pub const ALL: &[&str] = &[
    SOURCES,
    RUNS,
    QUARANTINE,
    SENSOR_READINGS,
    SENSOR_ROLLUPS,
    PRESENCE,
    OCCUPANCY,
    POINTS,
    SCANS,
    SCAN_IMAGES,
    MARKER_FRAMES,
    MARKER_POINTS,
    STEM_TRACKS,
    GROWTH_EVENTS,
    FORMATION_RUNS,
    CALIBRATION_RUNS,
    GROWTH_METRICS,
    HEIGHT_MAPS,
    GROWTH_CHANGE,
    SKELETONS,
    SHOOTS,
    GROWTH_PLACEMENTS,
];

#[cfg(test)]
mod tests {
    #[test]
    fn every_table_name_has_its_schema_and_every_schema_its_name() {
        let set = crate::schema::SchemaSet::embedded();
        let mut names: Vec<&str> = set.names().collect();
        names.sort();
        let mut all = super::ALL.to_vec();
        all.sort();
        assert_eq!(names, all);
    }
}
