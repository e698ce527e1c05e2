//! configs/mapping.toml documents the defaults; bad files are refused with the key named.

use std::path::Path;

use af_common::config::ConfigError;
use af_map::MapperConfig;

#[test]
fn shipped_file_is_the_defaults() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/mapping.toml");
    let c = MapperConfig::load(&path).unwrap();
    assert_eq!(c, MapperConfig::default());
    // Every default appears in the file: serialising the defaults gives exactly the file's keys.
    let text = std::fs::read_to_string(&path).unwrap();
    let keys_in_file: Vec<&str> = text
        .lines()
        .filter(|l| !l.starts_with('#') && l.contains('='))
        .map(|l| l.split('=').next().unwrap().trim())
        .collect();
    let defaults = toml::to_string(&MapperConfig::default()).unwrap();
    let default_keys: Vec<&str> =
        defaults.lines().filter(|l| l.contains('=')).map(|l| l.split('=').next().unwrap().trim()).collect();
    assert_eq!(keys_in_file.len(), default_keys.len());
    for k in default_keys {
        assert!(keys_in_file.contains(&k), "{k} is not documented in configs/mapping.toml");
    }
}

#[test]
fn unknown_keys_and_bad_values_are_errors() {
    assert!(MapperConfig::parse("").unwrap() == MapperConfig::default());
    let e = MapperConfig::parse("[verify]\nmin_inlier = 3\n").unwrap_err();
    assert!(matches!(e, ConfigError::Parse { .. }) && e.to_string().contains("min_inlier"), "{e}");
    let e = MapperConfig::parse("[nope]\n").unwrap_err();
    assert!(e.to_string().contains("nope"), "{e}");
    let e = MapperConfig::parse("[points]\nvoxel_size = 0.0\n").unwrap_err();
    assert!(matches!(&e, ConfigError::Invalid { key, .. } if key == "points.voxel_size"), "{e}");
    let c = MapperConfig::parse("[merge]\nmin_independent_distance = 2.5\n").unwrap();
    assert_eq!(c.merge.min_independent_distance, 2.5);
    assert_eq!(c.verify, MapperConfig::default().verify);
}
