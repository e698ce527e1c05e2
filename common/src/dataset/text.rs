//! The dataset's small text files: `timestamp path` lists, `audio.txt` and `sources.csv`.

use std::path::{Component, Path, PathBuf};

use super::{DatasetError, SourceRow};

/// One line of `rgb.txt`, `depth.txt` or `masks.txt`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct ListEntry {
    pub stamp: f64,
    /// Relative to the robot folder.
    pub rel: PathBuf,
    /// 1-based line in the list file.
    pub line: usize,
}

pub(crate) fn read_text(path: &Path) -> Result<String, DatasetError> {
    std::fs::read_to_string(path).map_err(|source| DatasetError::Io { path: path.to_path_buf(), source })
}

fn line_err(path: &Path, line: usize, reason: impl Into<String>) -> DatasetError {
    DatasetError::Line { path: path.to_path_buf(), line, reason: reason.into() }
}

/// Lines that carry data: not blank, not a `#` comment. Yields (1-based line number, trimmed text).
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

pub(crate) fn parse_stamp(s: &str, path: &Path, line: usize) -> Result<f64, DatasetError> {
    let t: f64 = s.parse().map_err(|_| line_err(path, line, format!("bad timestamp {s:?}")))?;
    if !t.is_finite() {
        return Err(line_err(path, line, format!("non-finite timestamp {s:?}")));
    }
    Ok(t)
}

/// Parses a TUM-style image list. Timestamps must be finite and strictly increasing (a replay plays frames in
/// file order, so a shuffled list is a broken dataset, not something to sort silently); paths must be relative
/// so that a dataset folder can be moved.
pub(crate) fn parse_list(text: &str, path: &Path) -> Result<Vec<ListEntry>, DatasetError> {
    let mut out: Vec<ListEntry> = Vec::new();
    for (line, l) in data_lines(text) {
        let fields: Vec<&str> = l.split_whitespace().collect();
        let [stamp, rel] = fields.as_slice() else {
            return Err(line_err(path, line, format!("expected `timestamp path`, found {} fields", fields.len())));
        };
        let stamp = parse_stamp(stamp, path, line)?;
        if let Some(prev) = out.last()
            && stamp <= prev.stamp
        {
            return Err(line_err(
                path,
                line,
                format!("timestamp {stamp} is not after {} (line {})", prev.stamp, prev.line),
            ));
        }
        let rel = PathBuf::from(rel);
        if rel.components().any(|c| !matches!(c, Component::Normal(_) | Component::CurDir)) {
            return Err(line_err(path, line, format!("path {} must be relative, inside the dataset", rel.display())));
        }
        out.push(ListEntry { stamp, rel, line });
    }
    Ok(out)
}

/// Reads a list and checks that every file it names exists under `dir`.
pub(crate) fn read_list(dir: &Path, name: &str) -> Result<Vec<ListEntry>, DatasetError> {
    let path = dir.join(name);
    let entries = parse_list(&read_text(&path)?, &path)?;
    for e in &entries {
        let file = dir.join(&e.rel);
        if !file.is_file() {
            return Err(DatasetError::MissingFile { path: file, reason: format!("listed in {name} line {}", e.line) });
        }
    }
    Ok(entries)
}

/// `audio.txt`: one number, the time of the first audio sample in seconds on the image clock.
pub(crate) fn parse_audio_start(text: &str, path: &Path) -> Result<f64, DatasetError> {
    let mut lines = data_lines(text);
    let Some((line, l)) = lines.next() else {
        return Err(line_err(path, 1, "no start time (expected one number, seconds on the image clock)"));
    };
    let t = parse_stamp(l, path, line)?;
    if let Some((line, _)) = lines.next() {
        return Err(line_err(path, line, "unexpected second value (audio.txt holds one start time)"));
    }
    Ok(t)
}

pub(crate) const SOURCES_HEADER: &str = "time_s,source,azimuth_deg,distance_m,in_view";

/// `sources.csv`: one row per active source per frame, times non-decreasing.
pub(crate) fn parse_sources(text: &str, path: &Path) -> Result<Vec<SourceRow>, DatasetError> {
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim())).filter(|(_, l)| !l.is_empty());
    match lines.next() {
        Some((_, h)) if h.split(',').map(str::trim).eq(SOURCES_HEADER.split(',')) => {}
        Some((line, h)) => {
            return Err(line_err(path, line, format!("header must be `{SOURCES_HEADER}`, found {h:?}")));
        }
        None => {
            return Err(line_err(path, 1, format!("empty file (expected header `{SOURCES_HEADER}`)")));
        }
    }
    let mut rows: Vec<SourceRow> = Vec::new();
    for (line, l) in lines {
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        let [time, source, azimuth, distance, in_view] = f.as_slice() else {
            return Err(line_err(path, line, format!("expected 5 comma-separated fields, found {}", f.len())));
        };
        let time = parse_stamp(time, path, line)?;
        if let Some(prev) = rows.last()
            && time < prev.time
        {
            return Err(line_err(path, line, format!("time {time} goes back (previous row {})", prev.time)));
        }
        if source.is_empty() {
            return Err(line_err(path, line, "empty source name"));
        }
        let number = |s: &str, what: &str| -> Result<f64, DatasetError> {
            s.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| line_err(path, line, format!("bad {what} {s:?}")))
        };
        let azimuth_deg = number(azimuth, "azimuth_deg")?;
        if !(azimuth_deg > -180.0 && azimuth_deg <= 180.0) {
            return Err(line_err(path, line, format!("azimuth_deg {azimuth_deg} outside (-180, 180]")));
        }
        let distance_m = number(distance, "distance_m")?;
        if distance_m <= 0.0 {
            return Err(line_err(path, line, format!("distance_m {distance_m} must be positive")));
        }
        let in_view = match *in_view {
            "true" | "1" => true,
            "false" | "0" => false,
            other => {
                return Err(line_err(path, line, format!("in_view must be true or false, found {other:?}")));
            }
        };
        rows.push(SourceRow { time, source: source.to_string(), azimuth_deg, distance_m, in_view });
    }
    Ok(rows)
}

/// Parses `rows` lines of whitespace-separated numbers, each with `cols` values (7-Scenes matrices).
pub(crate) fn parse_matrix<const R: usize, const C: usize>(
    text: &str,
    path: &Path,
) -> Result<[[f64; C]; R], DatasetError> {
    let mut m = [[0.0; C]; R];
    let mut n = 0;
    for (line, l) in data_lines(text) {
        if n == R {
            return Err(line_err(path, line, format!("more than {R} rows")));
        }
        let vals: Vec<&str> = l.split_whitespace().collect();
        if vals.len() != C {
            return Err(line_err(path, line, format!("expected {C} numbers, found {}", vals.len())));
        }
        for (k, v) in vals.iter().enumerate() {
            m[n][k] = v
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| line_err(path, line, format!("bad number {v:?}")))?;
        }
        n += 1;
    }
    if n != R {
        return Err(line_err(path, text.lines().count().max(1), format!("expected {R} rows, found {n}")));
    }
    Ok(m)
}

/// Writes a stamp in the shortest form that parses back to the same `f64`, so that list, ground-truth and
/// audio stamps written from one clock match exactly when read back.
pub(crate) fn format_stamp(t: f64) -> String {
    format!("{t}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> PathBuf {
        PathBuf::from("rgb.txt")
    }

    #[test]
    fn list_skips_comments_and_names_bad_lines() {
        let text = "# color images\n# timestamp filename\n\n0.5 rgb/000000.png\n0.6 rgb/000001.png\n";
        let l = parse_list(text, &p()).unwrap();
        assert_eq!(l.len(), 2);
        assert_eq!((l[1].stamp, l[1].line), (0.6, 5));
        let err = |text: &str| parse_list(text, &p()).unwrap_err().to_string();
        for (text, want) in [
            ("0.5 a.png\n0.4 b.png\n", "rgb.txt:2: timestamp 0.4 is not after 0.5"),
            ("0.5 a.png\n0.5 b.png\n", "rgb.txt:2: timestamp 0.5 is not after 0.5"),
            ("0.5 a.png\nnan b.png\n", "rgb.txt:2: non-finite"),
            ("0.5 a.png extra\n", "rgb.txt:1: expected `timestamp path`, found 3 fields"),
            ("0.5 ../a.png\n", "rgb.txt:1: path ../a.png must be relative"),
        ] {
            let e = err(text);
            assert!(e.starts_with(want), "{text:?}: {e}");
        }
    }

    #[test]
    fn audio_start_is_one_number() {
        assert_eq!(parse_audio_start("# start\n 1.25 \n", Path::new("audio.txt")).unwrap(), 1.25);
        assert!(parse_audio_start("1\n2\n", Path::new("audio.txt")).unwrap_err().to_string().contains(":2:"));
        assert!(parse_audio_start("", Path::new("audio.txt")).is_err());
    }

    #[test]
    fn sources_rows_are_checked() {
        let path = Path::new("sources.csv");
        let ok = format!("{SOURCES_HEADER}\n0.0,speaker,30.5,2.0,true\n0.0,fan,-179.0,1.5,0\n0.1,speaker,180,2.0,1\n");
        let rows = parse_sources(&ok, path).unwrap();
        assert_eq!(rows.len(), 3);
        assert!(!rows[1].in_view && rows[2].in_view && rows[2].azimuth_deg == 180.0);
        let bad = format!("{SOURCES_HEADER}\n0.0,speaker,-180,2.0,true\n");
        assert!(parse_sources(&bad, path).unwrap_err().to_string().contains("sources.csv:2:"));
        let back = format!("{SOURCES_HEADER}\n0.2,speaker,0,2.0,true\n0.1,speaker,0,2.0,true\n");
        assert!(parse_sources(&back, path).unwrap_err().to_string().contains("sources.csv:3:"));
        assert!(parse_sources("time,source\n", path).unwrap_err().to_string().contains("header"));
    }

    #[test]
    fn matrix_rows_and_columns_are_counted() {
        let path = Path::new("m.txt");
        let m = parse_matrix::<2, 2>("1 2\n3 4\n", path).unwrap();
        assert_eq!(m, [[1.0, 2.0], [3.0, 4.0]]);
        assert!(parse_matrix::<2, 2>("1 2\n3\n", path).unwrap_err().to_string().contains("m.txt:2:"));
        assert!(parse_matrix::<2, 2>("1 2\n", path).is_err());
        assert!(parse_matrix::<2, 2>("1 2\n3 inf\n", path).is_err());
    }
}
