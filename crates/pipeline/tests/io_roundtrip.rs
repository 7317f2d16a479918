//! Round trips through every writer, and conformance against real LAS/LAZ files.
//!
//! Tests that need `../shared/data` (beside the project root) run when it exists and say
//! clearly on stderr when it does not; all others run everywhere.

use std::io::Cursor;
use std::path::PathBuf;

use pipeline::cloud::{AttrData, Attribute, Format, PointCloud, ScalarType, SourceInfo};
use pipeline::geometry::{DVec3, Vec3};
use pipeline::io::{self, IoError, ReadOptions, WriteOptions};
use pipeline::labels::{Label, LasClassMap};
use pipeline::progress::Silent;
use synth::SynthParams;

fn shared(rel: &str) -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data").join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("SKIPPED: {} not found (CI has ../shared/data beside the clone)", p.display());
        None
    }
}

fn write_mem(cloud: &PointCloud, format: Format, labels: Option<&[Label]>) -> Vec<u8> {
    io::write(Cursor::new(Vec::new()), format, cloud, labels, &WriteOptions::default()).unwrap_or_else(|e| panic!("writing {format:?}: {e}")).into_inner()
}

fn read_mem(bytes: Vec<u8>, name: &str) -> PointCloud {
    io::read_file(Cursor::new(bytes), Some(name), &ReadOptions::default()).unwrap_or_else(|e| panic!("reading back {name}: {e}"))
}

/// A georeferenced cloud with doubles and a few attribute types.
fn georef_cloud() -> PointCloud {
    let world = [DVec3::new(551234.567, 5412345.678, 78.9), DVec3::new(551301.001, 5412299.999, 80.25), DVec3::new(551250.5, 5412400.125, 75.0)];
    let origin = DVec3::new(551235.0, 5412346.0, 0.0);
    let mut c = PointCloud {
        origin,
        points: world.iter().map(|w| (*w - origin).as_vec3()).collect(),
        color: None,
        intensity: None,
        attributes: vec![
            Attribute { name: "red".into(), data: AttrData::U8(vec![10, 20, 30]) },
            Attribute { name: "green".into(), data: AttrData::U8(vec![40, 50, 60]) },
            Attribute { name: "blue".into(), data: AttrData::U8(vec![70, 80, 90]) },
            Attribute { name: "intensity".into(), data: AttrData::U16(vec![100, 200, 65535]) },
            Attribute { name: "scalar_curvature".into(), data: AttrData::F32(vec![0.5, -1.25, 3.0e-7]) },
            Attribute { name: "segment_id".into(), data: AttrData::I32(vec![-5, 0, 123456]) },
        ],
        source: SourceInfo::generated(ScalarType::F64),
    };
    c.derive_views();
    c
}

fn assert_world_close(a: &PointCloud, b: &PointCloud, tol: f64, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}: point count");
    for i in 0..a.len() {
        let d = (a.world(i) - b.world(i)).abs().max_element();
        assert!(d <= tol, "{what}: point {i} moved by {d} m ({} vs {})", a.world(i), b.world(i));
    }
}

#[test]
fn georeferenced_coordinates_survive_every_format_within_a_millimetre() {
    let c = georef_cloud();
    for (format, name) in [(Format::Ply, "a.ply"), (Format::Las, "a.las"), (Format::Laz, "a.laz"), (Format::Xyz, "a.xyz")] {
        let back = read_mem(write_mem(&c, format, None), name);
        assert_world_close(&c, &back, 1e-3, name);
        let again = read_mem(write_mem(&back, format, None), name);
        assert_world_close(&c, &again, 1e-3, &format!("{name} twice"));
    }
    let w = c.world(0);
    assert!((w.x - 551234.567).abs() < 1e-3 && (w.y - 5412345.678).abs() < 1e-3 && (w.z - 78.9).abs() < 1e-3, "{w}");
}

#[test]
fn ply_round_trip_keeps_every_property_exactly() {
    let c = georef_cloud();
    let back = read_mem(write_mem(&c, Format::Ply, None), "a.ply");
    assert_eq!(back.attributes, c.attributes);
    assert_eq!(back.source.coord_type, ScalarType::F64, "large coordinates are written as double");
    assert_eq!(back.color, c.color);
}

#[test]
fn las_round_trip_keeps_attributes_as_extra_bytes() {
    let c = georef_cloud();
    let labels = Label::from_ids(&[1, 2, 8]);
    for (format, name) in [(Format::Las, "a.las"), (Format::Laz, "a.laz")] {
        let back = read_mem(write_mem(&c, format, Some(&labels)), name);
        let map = LasClassMap::default();
        let codes: Vec<u8> = match &back.attribute("classification").unwrap().data {
            AttrData::U8(v) => v.clone(),
            other => panic!("classification is {other:?}"),
        };
        assert_eq!(codes, vec![17, 64, 70], "{name}: label -> LAS code table");
        assert_eq!(codes.iter().map(|&c| map.label(c).unwrap()).collect::<Vec<_>>(), labels);
        assert_eq!(back.attribute("scalar_curvature").unwrap().data, c.attribute("scalar_curvature").unwrap().data, "{name}");
        assert_eq!(back.attribute("segment_id").unwrap().data, c.attribute("segment_id").unwrap().data, "{name}");
        assert_eq!(back.attribute("intensity").unwrap().data, c.attribute("intensity").unwrap().data, "{name}");
        assert_eq!(back.color, c.color, "{name}: RGB carried");
        assert_eq!(back.source.format, format);
    }
}

#[test]
fn synthetic_scan_round_trips_through_ply_to_a_fixed_point() {
    let c = synth::generate(&SynthParams { points: 30_000, seed: 9, georef: true, ..Default::default() }, &Silent);
    let back = read_mem(write_mem(&c, Format::Ply, None), "s.ply");
    assert_world_close(&c, &back, 1e-3, "synthetic");
    assert_eq!(back.attributes, c.attributes);
    assert_eq!(back.labels_from("label"), c.labels_from("label"));
    // Once read, write -> read is a fixed point: nothing drifts on repeated round trips.
    let b2 = write_mem(&back, Format::Ply, None);
    let b3 = write_mem(&read_mem(b2.clone(), "s.ply"), Format::Ply, None);
    assert!(b2 == b3, "second and third generation PLY differ");
}

#[test]
fn point_order_is_kept_by_every_writer() {
    let mut c = georef_cloud();
    c.points.reverse();
    for (format, name) in [(Format::Ply, "a.ply"), (Format::Las, "a.las"), (Format::Xyz, "a.xyz")] {
        let back = read_mem(write_mem(&c, format, None), name);
        assert_world_close(&c, &back, 1e-3, name);
    }
}

#[test]
fn unsupported_and_empty_inputs_have_their_own_errors() {
    let e = io::read(Cursor::new(b"\x89PNG\r\n\x1a\n\0\0\0\rIHDR".to_vec()), Some("mask.png"), &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, IoError::UnsupportedFormat { .. }), "{e}");
    let e = io::read(Cursor::new(Vec::new()), Some("a.ply"), &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, IoError::Empty), "{e}");
    let e = io::read(Cursor::new(b"LASF\0\0\0\0".to_vec()), Some("a.las"), &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, IoError::Io(_) | IoError::Las(_)), "truncated LAS header: {e}");
}

#[test]
fn max_points_limit_applies_to_every_reader() {
    let c = georef_cloud();
    let opts = ReadOptions { max_points: 2, ..Default::default() };
    for (format, name) in [(Format::Ply, "a.ply"), (Format::Las, "a.las"), (Format::Xyz, "a.xyz")] {
        let e = io::read_file(Cursor::new(write_mem(&c, format, None)), Some(name), &opts).unwrap_err();
        assert!(matches!(e, IoError::TooManyPoints { max: 2, .. }), "{name}: {e}");
    }
}

#[test]
fn truncated_las_body_is_reported() {
    let c = synth::generate(&SynthParams { points: 5_000, seed: 1, ..Default::default() }, &Silent);
    let mut bytes = write_mem(&c, Format::Las, None);
    let n = bytes.len();
    bytes.truncate(n - n / 3);
    let e = io::read_file(Cursor::new(bytes), Some("t.las"), &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, IoError::Truncated { .. } | IoError::Io(_) | IoError::Las(_)), "{e}");
}

#[derive(Clone, Copy)]
struct Expect {
    file: &'static str,
    points: usize,
    classes: &'static [(u8, usize)],
    first: [f64; 3],
    last: [f64; 3],
    intensity0: f64,
    rgb0: Option<[f64; 3]>,
}

#[test]
fn real_laspy_files_read_correctly() {
    // Expected values were read with laspy 2 from the same files.
    let simple = Expect {
        file: "simple.las",
        points: 1065,
        classes: &[(1, 789), (2, 276)],
        first: [637012.24, 849028.31, 431.66],
        last: [637342.85, 853240.32, 423.92],
        intensity0: 143.0,
        rgb0: Some([68.0, 77.0, 88.0]),
    };
    let cases = [
        simple,
        Expect { file: "simple.laz", ..simple },
        Expect {
            file: "autzen_trim.laz",
            points: 110000,
            classes: &[(1, 83893), (2, 26107)],
            first: [637177.98, 849393.95, 411.19],
            last: [636037.88, 849336.94, 423.2],
            intensity0: 4.0,
            rgb0: Some([84.0, 102.0, 93.0]),
        },
        Expect {
            file: "1_4_w_evlr.las",
            points: 1000,
            classes: &[(2, 1000)],
            first: [1694510.3869346841, 1816497.966263977, 5598.3596128149675],
            last: [1694291.6363326558, 1816493.0662305846, 5597.089652537912],
            intensity0: 41.0,
            rgb0: None,
        },
        Expect {
            file: "simple1_4.las",
            points: 22600,
            classes: &[(0, 22600)],
            first: [1.0, 1.0, 100.0],
            last: [226.0, 100.0, 185.0],
            intensity0: 0.0,
            rgb0: Some([25600.0, 26624.0, 26880.0]),
        },
        Expect { file: "extrabytes.las", ..simple },
    ];
    for e in cases {
        let Some(path) = shared(&format!("laspy/{}", e.file)) else {
            return;
        };
        let c = io::read_file(std::fs::File::open(&path).unwrap(), Some(e.file), &ReadOptions::default()).unwrap_or_else(|err| panic!("{}: {err}", e.file));
        assert_eq!(c.len(), e.points, "{}", e.file);
        let codes = match &c.attribute("classification").unwrap().data {
            AttrData::U8(v) => v.clone(),
            other => panic!("{other:?}"),
        };
        let mut h = [0u64; 256];
        codes.iter().for_each(|&c| h[c as usize] += 1);
        for &(code, n) in e.classes {
            assert_eq!(h[code as usize], n as u64, "{}: class {code}", e.file);
        }
        for (i, want) in [(0, e.first), (e.points - 1, e.last)] {
            let d = (c.world(i) - DVec3::from_array(want)).abs().max_element();
            // The precision contract (cloud.rs): half an f32 ulp of the local offset.
            assert!(d < 5e-4, "{}: point {i} is {} want {want:?}", e.file, c.world(i));
        }
        assert_eq!(c.attribute("intensity").unwrap().data.get_f64(0), e.intensity0, "{}", e.file);
        match e.rgb0 {
            Some(rgb) => {
                for (k, ch) in ["red", "green", "blue"].iter().enumerate() {
                    assert_eq!(c.attribute(ch).unwrap().data.get_f64(0), rgb[k], "{} {ch}", e.file);
                }
            }
            None => assert!(c.color.is_none(), "{}", e.file),
        }
    }
}

#[test]
fn las_extra_bytes_are_kept_under_their_names() {
    let Some(path) = shared("laspy/extrabytes.las") else {
        return;
    };
    let c = io::read_file(std::fs::File::open(&path).unwrap(), Some("extrabytes.las"), &ReadOptions::default()).unwrap();
    let get = |n: &str, i: usize| c.attributes.iter().find(|a| a.name == n).unwrap_or_else(|| panic!("no {n}")).data.get_f64(i);
    assert_eq!(get("Time", 0), 245380.0);
    assert_eq!(get("Time", 2), 245382.0);
    assert_eq!(get("Intensity", 1), 18.0);
    assert_eq!(get("Colors_0", 0), 68.0);
    assert_eq!(get("Colors_2", 1), 68.0);
    assert_eq!(get("Flags_1", 1), 2.0);
    assert_eq!(c.attributes.iter().find(|a| a.name == "Time").unwrap().data.scalar_type(), ScalarType::U64);
    // And they survive a write to LAS and back.
    let back = read_mem(write_mem(&c, Format::Las, None), "x.las");
    for name in ["Time", "Intensity", "Colors_0", "Flags_1", "Reserved_6"] {
        assert_eq!(back.attribute(name).map(|a| &a.data), c.attribute(name).map(|a| &a.data), "{name}");
    }
}

#[test]
fn real_text_scan_of_bridge_piers_reads() {
    let Some(path) = shared("lu-bridge3/pier_1.txt") else {
        return;
    };
    let c = io::read_file(std::fs::File::open(&path).unwrap(), Some("pier_1.txt"), &ReadOptions::default()).unwrap();
    assert_eq!(c.len(), 120_636);
    assert_eq!(c.points[0], Vec3::new(1.5215, 14.685, -1.6972));
    assert!(c.attributes.is_empty());
}

#[test]
fn las_header_claiming_more_records_than_the_file_holds_fails_fast() {
    // Found by fuzzing: a header with a huge point count and record length made the
    // decoder allocate count x length bytes.
    let c = synth::generate(&SynthParams { points: 2_000, seed: 2, ..Default::default() }, &Silent);
    let mut bytes = write_mem(&c, Format::Las, None);
    // LAS 1.4: legacy count at 107 (u32), 64-bit count at 247 (u64).
    bytes[107..111].copy_from_slice(&0u32.to_le_bytes());
    bytes[247..255].copy_from_slice(&(50_000_000u64).to_le_bytes());
    let e = io::read_file(Cursor::new(bytes), Some("x.las"), &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, IoError::Truncated { declared: 50_000_000, .. } | IoError::Las(_)), "{e}");
}

#[test]
fn las_extended_vlr_longer_than_the_file_is_refused() {
    // Found by fuzzing: an EVLR length of 0x4c00000000000000 made `las` size a buffer by it.
    let Some(path) = shared("laspy/1_4_w_evlr.las") else {
        return;
    };
    let mut bytes = std::fs::read(path).unwrap();
    let first = u64::from_le_bytes(bytes[235..243].try_into().unwrap()) as usize;
    bytes[first + 20..first + 28].copy_from_slice(&0x4c00_0000_0000_0000u64.to_le_bytes());
    let e = io::read_file(Cursor::new(bytes), Some("x.las"), &ReadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("beyond the end of the file"), "{e}");
}

#[test]
fn laz_chunk_table_claiming_billions_of_chunks_is_refused() {
    // Found by fuzzing: `laz` reserved a vector by the chunk count (48 GB).
    let Some(path) = shared("laspy/simple.laz") else { return };
    let mut bytes = std::fs::read(path).unwrap();
    let data = u32::from_le_bytes(bytes[96..100].try_into().unwrap()) as usize;
    let table = i64::from_le_bytes(bytes[data..data + 8].try_into().unwrap()) as usize;
    bytes[table + 4..table + 8].copy_from_slice(&0x0b60_09b1u32.to_le_bytes());
    let e = io::read_file(Cursor::new(bytes), Some("x.laz"), &ReadOptions::default()).unwrap_err();
    assert!(e.to_string().contains("chunk table claims"), "{e}");
}

#[test]
fn laz_decoder_panics_become_errors() {
    // Found by fuzzing: laz's arithmetic decoder indexes out of bounds on this file.
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/fuzz_laz_decoder_panic.laz")).unwrap();
    let e = io::read_file(Cursor::new(bytes), Some("x.laz"), &ReadOptions::default()).unwrap_err();
    assert!(matches!(e, IoError::Las(_)), "{e}");
}

/// A LAS 1.4 file as survey software writes it: a WKT CRS (EPSG:25832), a vendor VLR and an
/// EVLR, ground / vegetation / noise / unclassified points.
fn surveyed_las() -> Vec<u8> {
    const WKT: &str = r#"PROJCS["ETRS89 / UTM zone 32N",GEOGCS["ETRS89",DATUM["European_Terrestrial_Reference_System_1989",SPHEROID["GRS 1980",6378137,298.257222101,AUTHORITY["EPSG","7019"]],AUTHORITY["EPSG","6258"]],PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433],AUTHORITY["EPSG","4258"]],PROJECTION["Transverse_Mercator"],PARAMETER["central_meridian",9],PARAMETER["scale_factor",0.9996],PARAMETER["false_easting",500000],UNIT["metre",1],AUTHORITY["EPSG","25832"]]"#;
    let mut b = las::Builder::from((1, 4));
    b.point_format = las::point::Format::new(6).unwrap();
    b.vlrs.push(las::Vlr { user_id: "LASF_Projection".into(), record_id: 2112, description: "OGC WKT".into(), data: WKT.as_bytes().to_vec() });
    b.vlrs.push(las::Vlr { user_id: "SurveyCo".into(), record_id: 7, description: "station list".into(), data: vec![1, 2, 3] });
    b.evlrs.push(las::Vlr { user_id: "SurveyCo".into(), record_id: 8, description: "trajectory".into(), data: vec![9; 100] });
    b.transforms = las::Vector {
        x: las::Transform { scale: 0.001, offset: 500000.0 },
        y: las::Transform { scale: 0.001, offset: 5400000.0 },
        z: las::Transform { scale: 0.001, offset: 0.0 },
    };
    let mut w = las::Writer::new(Cursor::new(Vec::new()), b.into_header().unwrap()).unwrap();
    for (k, class) in [2u8, 3, 7, 1].iter().enumerate() {
        let p = las::Point {
            x: 500010.0 + k as f64,
            y: 5400020.0,
            z: 30.0 + k as f64,
            classification: las::point::Classification::new(*class).unwrap(),
            gps_time: Some(0.0),
            ..Default::default()
        };
        w.write_point(p).unwrap();
    }
    w.into_inner().unwrap().into_inner()
}

/// The classification codes of a LAS file, in point order.
fn class_codes(bytes: Vec<u8>) -> Vec<u8> {
    match &read_mem(bytes, "c.las").attribute("classification").expect("classification").data {
        AttrData::U8(v) => v.clone(),
        other => panic!("classification stored as {other:?}"),
    }
}

#[test]
fn las_keeps_the_crs_every_record_and_the_surveyors_classes() {
    let cloud = read_mem(surveyed_las(), "survey.las");
    let crs = cloud.source.crs().expect("the CRS is read");
    assert_eq!(crs.epsg, Some(25832), "{crs:?}");
    assert!(crs.wkt.as_deref().unwrap().starts_with("PROJCS[\"ETRS89 / UTM zone 32N\""));
    // Labels: three points other, one deck.
    let labels = Label::from_ids(&[0, 0, 0, 1]);
    for (labels, what, format) in
        [(Some(&labels[..]), "segment", Format::Las), (None, "convert", Format::Las), (Some(&labels[..]), "segment to LAZ", Format::Laz)]
    {
        let bytes = write_mem(&cloud, format, labels);
        let h = las::Reader::new(Cursor::new(bytes.clone())).unwrap().header().clone();
        let find = |user: &str, id: u16| h.all_vlrs().find(|v| v.user_id == user && v.record_id == id).cloned();
        let wkt = find("LASF_Projection", 2112).unwrap_or_else(|| panic!("{what}: WKT kept"));
        assert_eq!(wkt.data, crs.wkt.as_ref().unwrap().as_bytes(), "{what}: WKT verbatim");
        assert!(h.has_wkt_crs(), "{what}");
        assert_eq!(find("SurveyCo", 7).unwrap().data, vec![1, 2, 3], "{what}: vendor VLR");
        assert_eq!(h.evlrs().iter().find(|v| v.user_id == "SurveyCo").map(|v| v.data.len()), Some(100), "{what}: EVLR stays an EVLR");
        let classes = class_codes(bytes.clone());
        let lookup = find("LASF_Spec", 0);
        match labels {
            Some(_) => {
                // `other` keeps ground 2, vegetation 3 and noise 7; deck is 17.
                assert_eq!(classes, vec![2, 3, 7, 17]);
                let table = lookup.expect("a Classification Lookup VLR names the classes").data;
                let name = |code: usize| String::from_utf8_lossy(&table[code * 16 + 1..code * 16 + 16]).trim_end_matches('\0').to_string();
                assert_eq!((table.len(), name(17), name(64), name(66), name(2)), (4096, "deck".into(), "parapet".into(), "pier_cap".into(), "ground".into()));
            }
            None => assert_eq!(classes, vec![2, 3, 7, 1], "convert keeps every class"),
        }
        // And the CRS survives a second generation, with no LASzip record carried into it.
        let again = read_mem(bytes, "again.las");
        assert_eq!(again.source.crs().and_then(|c| c.epsg), Some(25832), "{what}");
        assert!(again.source.las_records.iter().all(|r| r.user_id != "laszip encoded"), "{what}");
        if format == Format::Laz {
            let laz_again = write_mem(&again, Format::Laz, labels);
            assert_eq!(class_codes(laz_again), vec![2, 3, 7, 17], "LAZ -> LAZ");
        }
    }
    // `other` over a code bridgeseg uses for a component (a previous run's pier, 65) is 1.
    let mut again = cloud.clone();
    if let Some(a) = again.attributes.iter_mut().find(|a| a.name == "classification") {
        a.data = AttrData::U8(vec![65, 3, 7, 1]);
    }
    let bytes = write_mem(&again, Format::Las, Some(&labels));
    assert_eq!(class_codes(bytes), vec![1, 3, 7, 17]);
}

#[test]
fn text_with_quoted_headers_decimal_commas_and_a_class_column() {
    let read =
        |text: &str| io::read_file(Cursor::new(text.as_bytes().to_vec()), Some("a.csv"), &ReadOptions::default()).unwrap_or_else(|e| panic!("{text:?}: {e}"));
    let quoted = read("\"x\",\"y\",\"z\",\"Classification\"\n1.5,2.5,3.5,2\n4,5,6,9\n");
    assert_eq!(quoted.len(), 2);
    assert!((quoted.world(0) - DVec3::new(1.5, 2.5, 3.5)).length() < 1e-6);
    assert_eq!(quoted.attribute("classification").expect("Classification is the class column").data.get_f64(1), 9.0);
    // Decimal commas with semicolons: no header taken from the first row.
    let comma = read("1,5;2,5;3,5\n4,25;5;6\n");
    assert_eq!(comma.len(), 2, "the first row is a point");
    assert!((comma.world(1) - DVec3::new(4.25, 5.0, 6.0)).length() < 1e-6);
    // A quoted field may hold the delimiter; `class` also names the class column.
    let named = read("x;y;z;class;\"note; free text\"\n1;2;3;6;7\n");
    assert_eq!(named.attribute("classification").unwrap().data.get_f64(0), 6.0);
    // The class column reaches the LAS classification.
    let las = read_mem(write_mem(&quoted, Format::Las, None), "q.las");
    assert_eq!(las.attribute("classification").unwrap().data.get_f64(1), 9.0);
}

#[test]
fn real_e57_files_read_with_clear_errors_for_broken_ones() {
    let Some(dir) = shared("e57") else { return };
    let read = |name: &str| io::read_file(std::fs::File::open(dir.join(name)).unwrap(), Some(name), &ReadOptions::default());
    // The bunny as double, float and 24-bit scaled integers: the same 30,571 points.
    let double = read("bunnyDouble.e57").unwrap();
    assert_eq!((double.len(), double.source.format), (30_571, Format::E57));
    for other in ["bunnyFloat.e57", "bunnyInt24.e57"] {
        let c = read(other).unwrap();
        assert_eq!(c.len(), 30_571, "{other}");
        let worst = (0..c.len()).step_by(101).map(|i| (c.world(i) - double.world(i)).abs().max_element()).fold(0.0, f64::max);
        assert!(worst < 1e-3, "{other}: {worst} m from the double file");
    }
    // A FARO excerpt with RGB (bounds from the file's own header).
    let rgb = read("tinyCartesianFloatRgb.e57").unwrap();
    assert_eq!(rgb.len(), 2090);
    assert!(rgb.color.is_some(), "colour read");
    let (lo, hi) = rgb.world_bounds();
    assert!(lo.x > -9.78 && hi.x < -6.77 && lo.z > 295.5 && hi.z < 298.54, "{lo} {hi}");
    // Spherical coordinates: every other point holds a direction only and is dropped, counted.
    let sph = read("tiny_spherical.e57").unwrap();
    assert_eq!(sph.len(), 180);
    assert!(sph.source.warnings.iter().any(|w| w.contains("180 points without a range")), "{:?}", sph.source.warnings);
    // Broken files: clear errors, no panic.
    let e = read("corrupt_crc.e57").unwrap_err();
    assert!(matches!(e, IoError::E57(_)) && e.to_string().contains("checksum"), "{e}");
    assert!(matches!(read("empty.e57").unwrap_err(), IoError::Empty));
    assert!(matches!(read("empty_pc.e57").unwrap_err(), IoError::Empty));
    // Truncated: every prefix of a good file fails cleanly.
    let bytes = std::fs::read(dir.join("tinyCartesianFloatRgb.e57")).unwrap();
    for cut in [40, 1024, bytes.len() / 2, bytes.len() - 1] {
        let r = io::read_file(Cursor::new(bytes[..cut].to_vec()), Some("cut.e57"), &ReadOptions::default());
        assert!(r.is_err(), "a file cut at {cut} bytes reads");
    }
}

#[test]
fn e57_scans_are_placed_by_their_poses() {
    // Two scans of the same three points, the second posed 90° about z and 10 m east, as a
    // registered project stores them; written by the e57 crate's writer.
    let path = tempfile::NamedTempFile::new().unwrap();
    {
        let mut w = e57::E57Writer::from_file(path.path(), "{file}").unwrap();
        for (k, pose) in [
            None,
            Some(e57::Transform {
                rotation: e57::Quaternion { w: std::f64::consts::FRAC_1_SQRT_2, x: 0.0, y: 0.0, z: std::f64::consts::FRAC_1_SQRT_2 },
                translation: e57::Translation { x: 10.0, y: 0.0, z: 0.0 },
            }),
        ]
        .into_iter()
        .enumerate()
        {
            let proto = vec![
                e57::Record::CARTESIAN_X_F64,
                e57::Record::CARTESIAN_Y_F64,
                e57::Record::CARTESIAN_Z_F64,
                e57::Record { name: e57::RecordName::Intensity, data_type: e57::RecordDataType::Integer { min: 0, max: 100 } },
            ];
            let mut pc = w.add_pointcloud(&format!("{{scan{k}}}"), proto).unwrap();
            pc.set_transform(pose);
            for (x, y, z, i) in [(1.0, 0.0, 0.0, 0), (0.0, 2.0, 0.0, 50), (0.0, 0.0, 3.0, 100)] {
                pc.add_point(vec![e57::RecordValue::Double(x), e57::RecordValue::Double(y), e57::RecordValue::Double(z), e57::RecordValue::Integer(i)])
                    .unwrap();
            }
            pc.finalize().unwrap();
        }
        w.finalize().unwrap();
    }
    let c = io::read_file(std::fs::File::open(path.path()).unwrap(), Some("posed.e57"), &ReadOptions::default()).unwrap();
    assert_eq!(c.len(), 6);
    assert_eq!(c.source.detail, "E57, 2 scans");
    // Scan 1: x -> y, y -> -x, then +10 m in x.
    let want = [(1.0, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, 0.0, 3.0), (10.0, 1.0, 0.0), (8.0, 0.0, 0.0), (10.0, 0.0, 3.0)];
    for (i, w) in want.iter().enumerate() {
        assert!((c.world(i) - DVec3::new(w.0, w.1, w.2)).length() < 1e-6, "point {i}: {} vs {w:?}", c.world(i));
    }
    assert_eq!(c.attribute("scan_index").unwrap().data.get_f64(4), 1.0);
    assert_eq!(c.attribute("intensity").unwrap().data.get_f64(1), 0.5, "normalised by the limits");
}
