//! Mapping configuration (`configs/mapping.toml` documents every key with its default).

use std::path::Path;

use af_common::config::{ConfigError, Validate};
use serde::{Deserialize, Serialize};

use crate::database::DatabaseConfig;
use crate::verify::VerifyConfig;

/// Everything the [`crate::mapper::Mapper`] can be told. Every table and key is optional (defaults below)
/// and unknown keys are errors.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapperConfig {
    pub database: DatabaseConfig,
    pub verify: VerifyConfig,
    pub merge: MergeConfig,
    pub graph: GraphConfig,
    pub points: PointsConfig,
}

/// Outlier-robust acceptance of loops between maps not yet merged (see [`crate::mapper`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MergeConfig {
    /// Two loops confirm each other only when their places (inlier centroids) are, in both maps, at least
    /// `max(min_independent_distance, independence_extent_factor * (extent_1 + extent_2))` apart (metres;
    /// `extent` is the RMS distance of a loop's inliers from their centroid): two views of one repeated
    /// pattern see the same points and are not independent evidence, however far apart the cameras were.
    pub min_independent_distance: f64,
    pub independence_extent_factor: f64,
    /// Largest disagreement of two loops' map-to-map transforms, evaluated at the loops' places: metres,
    /// plus metres per metre between the places (odometry drift between them).
    pub translation_tolerance: f64,
    pub translation_tolerance_per_m: f64,
    /// Same for the rotation: degrees, plus degrees per metre.
    pub rotation_tolerance_deg: f64,
    pub rotation_tolerance_deg_per_m: f64,
    /// Pending loops kept per pair of merged maps; the oldest is dropped beyond it.
    pub max_pending: usize,
    /// A second way for two loops to confirm each other when the maps share only one place (a robot that
    /// continues where another stopped; a small scene): both have a view consistency
    /// ([`crate::verify::view_consistency`]) of at least this, they come from different query keyframes
    /// and match different keyframes, and they agree within the base tolerances. Above 1 disables it.
    pub single_place_view_consistency: f64,
}

impl Default for MergeConfig {
    fn default() -> Self {
        Self {
            min_independent_distance: 1.0,
            independence_extent_factor: 1.0,
            translation_tolerance: 0.3,
            translation_tolerance_per_m: 0.05,
            rotation_tolerance_deg: 3.0,
            rotation_tolerance_deg_per_m: 0.3,
            max_pending: 200,
            single_place_view_consistency: 0.57,
        }
    }
}

/// The shared pose graph.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraphConfig {
    /// GNC-TLS inlier bound on a loop edge's squared error `e^T Omega e` (16.81: 99 % chi-square, 6 dof).
    pub gnc_threshold: f64,
    /// Linearisations per optimisation at most.
    pub max_iterations: usize,
    /// Loop edges added since the last full GNC (every loop re-judged) after which the next optimisation
    /// runs the full GNC again; in between only new loops are judged (see [`crate::mapper`], "Incremental
    /// optimisation"). 1 re-judges everything whenever loops were added.
    pub full_gnc_every: usize,
    /// ... or this fraction of all loop edges in the graph, whichever is more: a full GNC costs in proportion
    /// to the graph, so re-judging after a fixed count would make its share grow with the map.
    pub full_gnc_fraction: f64,
    /// Linearisations of the incremental solve at most (the graph keeps converging over later calls).
    pub incremental_iterations: usize,
    /// Nodes (keyframes added since the last factorisation, plus older keyframes their edges reach) the
    /// incremental solve may border the held Cholesky factor with before it factorises again
    /// ([`af_graph::Optimizer`], "Extending the held factor"); 0 factorises on every optimisation.
    pub incremental_extension: usize,
    /// Odometry standard deviations assumed for a keyframe sent without an odometry edge in an epoch that
    /// already has keyframes (it is then linked to the epoch's latest keyframe through the odom poses).
    pub fallback_odometry_translation: f64,
    pub fallback_odometry_rotation_deg: f64,
}

impl Default for GraphConfig {
    fn default() -> Self {
        Self {
            gnc_threshold: 16.81,
            max_iterations: 50,
            full_gnc_every: 50,
            full_gnc_fraction: 0.1,
            incremental_iterations: 1,
            incremental_extension: 48,
            fallback_odometry_translation: 0.05,
            fallback_odometry_rotation_deg: 2.0,
        }
    }
}

/// The merged map's points in snapshots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PointsConfig {
    /// Voxel edge of the downsampling, metres (one point, the centroid, per voxel, robot and merged map).
    pub voxel_size: f64,
    /// Feature points deeper than this (metres) are left out: depth noise grows with the square of it.
    pub max_depth: f64,
}

impl Default for PointsConfig {
    fn default() -> Self {
        Self { voxel_size: 0.05, max_depth: 6.0 }
    }
}

fn check(ok: bool, key: &str, reason: &str) -> Result<(), (String, String)> {
    if ok { Ok(()) } else { Err((key.to_string(), reason.to_string())) }
}

impl Validate for MapperConfig {
    fn validate(&self) -> Result<(), (String, String)> {
        let d = &self.database;
        check(d.min_score.is_finite() && d.min_score >= 0.0, "database.min_score", "must be >= 0")?;
        check(d.min_score_ratio.is_finite() && d.min_score_ratio >= 0.0, "database.min_score_ratio", "must be >= 0")?;
        check(
            d.group_ratio.is_finite() && (0.0..=1.0).contains(&d.group_ratio),
            "database.group_ratio",
            "must be in [0, 1]",
        )?;
        let v = &self.verify;
        check(v.max_hamming <= 256, "verify.max_hamming", "must be <= 256")?;
        check(v.view_hamming <= 256, "verify.view_hamming", "must be <= 256")?;
        check(v.ratio > 0.0 && v.ratio <= 1.0, "verify.ratio", "must be in (0, 1]")?;
        check(v.ransac_iterations > 0, "verify.ransac_iterations", "must be positive")?;
        for (key, x) in [
            ("verify.inlier_distance", v.inlier_distance),
            ("verify.inlier_distance_per_m", v.inlier_distance_per_m),
            ("verify.min_inlier_ratio", v.min_inlier_ratio),
            ("verify.min_spread", v.min_spread),
            ("verify.view_radius_per_m", v.view_radius_per_m),
        ] {
            check(x.is_finite() && x >= 0.0, key, "must be finite and >= 0")?;
        }
        check(v.inlier_distance > 0.0, "verify.inlier_distance", "must be positive")?;
        check(v.min_inliers >= 3, "verify.min_inliers", "must be at least 3")?;
        for (key, x) in [
            ("verify.sigma_floor", v.sigma_floor),
            ("verify.view_radius", v.view_radius),
            ("verify.floor_translation", v.floor_translation),
            ("verify.floor_rotation_deg", v.floor_rotation_deg),
            ("graph.gnc_threshold", self.graph.gnc_threshold),
            ("graph.fallback_odometry_translation", self.graph.fallback_odometry_translation),
            ("graph.fallback_odometry_rotation_deg", self.graph.fallback_odometry_rotation_deg),
            ("points.voxel_size", self.points.voxel_size),
            ("points.max_depth", self.points.max_depth),
        ] {
            check(x.is_finite() && x > 0.0, key, "must be finite and positive")?;
        }
        let m = &self.merge;
        for (key, x) in [
            ("merge.min_independent_distance", m.min_independent_distance),
            ("merge.single_place_view_consistency", m.single_place_view_consistency),
            ("merge.independence_extent_factor", m.independence_extent_factor),
            ("merge.translation_tolerance", m.translation_tolerance),
            ("merge.translation_tolerance_per_m", m.translation_tolerance_per_m),
            ("merge.rotation_tolerance_deg", m.rotation_tolerance_deg),
            ("merge.rotation_tolerance_deg_per_m", m.rotation_tolerance_deg_per_m),
        ] {
            check(x.is_finite() && x >= 0.0, key, "must be finite and >= 0")?;
        }
        check(m.max_pending > 0, "merge.max_pending", "must be positive")?;
        check(self.graph.incremental_iterations > 0, "graph.incremental_iterations", "must be positive")?;
        check(
            self.graph.full_gnc_fraction.is_finite() && self.graph.full_gnc_fraction >= 0.0,
            "graph.full_gnc_fraction",
            "must be finite and >= 0",
        )?;
        check(self.graph.full_gnc_every > 0, "graph.full_gnc_every", "must be positive")?;
        check(self.graph.max_iterations > 0, "graph.max_iterations", "must be positive")
    }
}

impl MapperConfig {
    /// Reads a TOML file; unknown keys and invalid values are errors naming the key.
    pub fn load(path: &Path) -> Result<MapperConfig, ConfigError> {
        af_common::config::load(path)
    }

    pub fn parse(text: &str) -> Result<MapperConfig, ConfigError> {
        af_common::config::parse(text, Path::new("<mapping config>"))
    }
}
