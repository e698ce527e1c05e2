//! PLY writer/reader round trips and rejection of malformed files.

use af_common::ply::{PlyError, PlyFormat, PlyScalar, PointCloud, load_ply, read_ply, save_ply, write_ply};

/// A deterministic cloud with values that are not exactly representable as f32 (so Float vs Double matters).
fn cloud(n: usize, colored: bool) -> PointCloud {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let points = (0..n).map(|_| [0, 1, 2].map(|_| (next() % 2_000_000) as f64 / 1e5 - 10.0 + 1.0 / 3.0)).collect();
    let colors = colored.then(|| (0..n).map(|_| [0, 1, 2].map(|_| (next() % 256) as u8)).collect());
    PointCloud { points, colors }
}

fn encode(c: &PointCloud, f: PlyFormat, s: PlyScalar) -> Vec<u8> {
    let mut out = Vec::new();
    write_ply(&mut out, c, f, s).unwrap();
    out
}

#[test]
fn every_encoding_round_trips() {
    for colored in [false, true] {
        let c = cloud(500, colored);
        for format in [PlyFormat::Ascii, PlyFormat::BinaryLittleEndian] {
            // Double keeps f64 bit-exactly, in ASCII too (shortest round-trip decimal form).
            let back = read_ply(&encode(&c, format, PlyScalar::Double)[..]).unwrap();
            assert_eq!(back, c, "{format:?} double colored={colored}");
            // Float keeps exactly the f32 rounding of every coordinate.
            let back = read_ply(&encode(&c, format, PlyScalar::Float)[..]).unwrap();
            assert_eq!(back.colors, c.colors);
            assert_eq!(back.points.len(), c.points.len());
            for (b, p) in back.points.iter().zip(&c.points) {
                assert_eq!(*b, p.map(|v| v as f32 as f64), "{format:?} float");
                assert!((b[0] - p[0]).abs() < 2e-6, "f32 precision at |x| < 11 m");
            }
        }
    }
}

#[test]
fn binary_layout_is_packed_little_endian() {
    let c = PointCloud { points: vec![[1.0, -2.0, 0.5]], colors: Some(vec![[10, 20, 30]]) };
    let bytes = encode(&c, PlyFormat::BinaryLittleEndian, PlyScalar::Float);
    let header_end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = std::str::from_utf8(&bytes[..header_end]).unwrap();
    assert!(header.contains("format binary_little_endian 1.0\n"));
    assert!(header.contains("property float x\nproperty float y\nproperty float z\n"));
    assert!(header.contains("property uchar red\nproperty uchar green\nproperty uchar blue\n"));
    let mut body = Vec::new();
    for v in [1.0f32, -2.0, 0.5] {
        body.extend_from_slice(&v.to_le_bytes());
    }
    body.extend_from_slice(&[10, 20, 30]);
    assert_eq!(&bytes[header_end..], &body[..]);
}

#[test]
fn files_round_trip_and_empty_clouds_work() {
    let dir = std::env::temp_dir().join(format!("af-ply-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("cloud.ply");
    let c = cloud(200, true);
    save_ply(&path, &c, PlyFormat::BinaryLittleEndian, PlyScalar::Double).unwrap();
    assert_eq!(load_ply(&path).unwrap(), c);
    let empty = PointCloud::default();
    save_ply(&path, &empty, PlyFormat::Ascii, PlyScalar::Float).unwrap();
    assert!(load_ply(&path).unwrap().is_empty());
    let e = load_ply(dir.join("absent.ply")).unwrap_err().to_string();
    assert!(e.contains("absent.ply"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn reader_accepts_foreign_property_order_and_extra_properties() {
    let text = "ply\nformat ascii 1.0\ncomment from another tool\nelement vertex 2\nproperty uchar red\n\
                property float nx\nproperty double z\nproperty double x\nproperty uchar green\nproperty double y\n\
                property uchar blue\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n\
                1 0.5 3 1 2 2 3\n4 0.5 6 4 5 5 6\n";
    let c = read_ply(text.as_bytes()).unwrap();
    assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]]);
    assert_eq!(c.colors, Some(vec![[1, 2, 3], [4, 5, 6]]));
}

fn read_err(bytes: &[u8]) -> String {
    read_ply(bytes).unwrap_err().to_string()
}

#[test]
fn malformed_files_are_rejected_with_a_location() {
    let c = cloud(10, true);
    // Truncated binary data names the vertex where the data ran out.
    let bin = encode(&c, PlyFormat::BinaryLittleEndian, PlyScalar::Float);
    let e = read_err(&bin[..bin.len() - 5]);
    assert!(e.contains("vertex 9") && e.contains("truncated"), "{e}");
    // ASCII: a bad value names the vertex and the file line.
    let text = String::from_utf8(encode(&c, PlyFormat::Ascii, PlyScalar::Double)).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    let header_lines = lines.iter().position(|l| *l == "end_header").unwrap() + 1;
    let mut broken: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
    broken[header_lines + 3] = "1.0 abc 2.0 1 2 3".into();
    let e = read_err(broken.join("\n").as_bytes());
    assert!(e.contains("vertex 3") && e.contains(&format!("line {}", header_lines + 4)), "{e}");
    // Colour out of uchar range.
    broken[header_lines + 3] = "1.0 1.0 2.0 1 256 3".into();
    assert!(read_err(broken.join("\n").as_bytes()).contains("bad green"));
    // Fewer vertices than announced.
    let e = read_err(lines[..header_lines + 4].join("\n").as_bytes());
    assert!(e.contains("vertex 4") && e.contains("announces 10"), "{e}");
    // Header problems name the header line.
    let e = read_err(b"ply\nformat binary_big_endian 1.0\nelement vertex 0\nend_header\n");
    assert!(e.contains("header line 2") && e.contains("binary_big_endian"), "{e}");
    let e = read_err(b"PLY\n");
    assert!(e.contains("header line 1"), "{e}");
    let e = read_err(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n");
    assert!(e.contains("lacks x, y or z"), "{e}");
    let e = read_err(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n");
    assert!(e.contains("end_header"), "{e}");
    let e = read_err(
        b"ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\nproperty float z\n\
          element face 3\nproperty list uchar int vertex_indices\nend_header\n",
    );
    assert!(e.contains("unsupported element face"), "{e}");
    let e = read_err(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 nan 2\n");
    assert!(e.contains("non-finite"), "{e}");
}

#[test]
fn announced_size_is_checked_against_the_file_before_allocating() {
    let dir = std::env::temp_dir().join(format!("af-ply-huge-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("huge.ply");
    let header = "ply\nformat binary_little_endian 1.0\nelement vertex 18446744073709551615\n\
                  property double x\nproperty double y\nproperty double z\nend_header\n";
    std::fs::write(&path, header).unwrap();
    let e = load_ply(&path).unwrap_err();
    assert!(matches!(e, PlyError::Data { vertex: 0, .. }), "{e}");
    assert!(e.to_string().contains("do not fit"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
    // From a stream the size is unknown: the reader must fail on truncation, not allocate the announced count.
    assert!(read_err(header.as_bytes()).contains("truncated"));
}

#[test]
fn writer_rejects_inconsistent_clouds() {
    let write = |points: Vec<[f64; 3]>, colors, scalar| {
        let c = PointCloud { points, colors };
        write_ply(Vec::new(), &c, PlyFormat::BinaryLittleEndian, scalar)
    };
    let e = write(vec![[0.0; 3]; 2], Some(vec![[0; 3]]), PlyScalar::Float).unwrap_err();
    assert!(e.to_string().contains("1 colours for 2 points"), "{e}");
    assert!(write(vec![[0.0, f64::NAN, 0.0]], None, PlyScalar::Double).is_err());
    assert!(write(vec![[1e300, 0.0, 0.0]], None, PlyScalar::Float).is_err());
    assert!(write(vec![[1e300, 0.0, 0.0]], None, PlyScalar::Double).is_ok());
}
