//! The NPY reader on hand-built files of every supported kind, its errors, and the real FACEGOOD
//! arrays where ../shared/data exists.

use std::path::PathBuf;

use audio2rig_core::formats::npy::{self, NpyData};

/// An .npy file: magic, version, header length, the header padded to 64 bytes, then `data`.
fn npy_bytes(major: u8, header: &str, data: &[u8]) -> Vec<u8> {
    let prefix = if major == 1 { 10 } else { 12 };
    let mut header = header.to_string();
    while !(prefix + header.len() + 1).is_multiple_of(64) {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY".to_vec();
    out.extend([major, 0]);
    if major == 1 {
        out.extend((header.len() as u16).to_le_bytes());
    } else {
        out.extend((header.len() as u32).to_le_bytes());
    }
    out.extend(header.as_bytes());
    out.extend(data);
    out
}

fn f64s_le(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

const M: [f64; 6] = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];

#[track_caller]
fn assert_err<T: std::fmt::Debug>(result: audio2rig_core::Result<T>, fragments: &[&str]) {
    let message = result.expect_err("expected an error").to_string();
    assert!(
        message.contains("take.npy"),
        "message {message:?} does not name the file"
    );
    for f in fragments {
        assert!(
            message.contains(f),
            "message {message:?} does not say {f:?}"
        );
    }
}

#[test]
fn reads_f8_c_order_v1() {
    let bytes = npy_bytes(
        1,
        "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }",
        &f64s_le(&M),
    );
    let m = npy::from_slice(&bytes, "take.npy")
        .unwrap()
        .into_matrix("take.npy")
        .unwrap();
    assert_eq!((m.rows, m.cols), (2, 3));
    assert_eq!(m.data, M);
    assert_eq!(m.row(1), &[4.0, 5.0, 6.0]);
    assert_eq!(m.column(2), vec![3.0, 6.0]);
}

#[test]
fn reads_python2_headers() {
    let header = "{'descr': '<f8', 'fortran_order': False, 'shape': (2L, 3L), }";
    let a = npy::from_slice(&npy_bytes(1, header, &f64s_le(&M)), "take.npy").unwrap();
    assert_eq!(a.shape, vec![2, 3]);
    let header = "{u'descr': u'<f8', u'fortran_order': False, u'shape': (6L,)}";
    let a = npy::from_slice(&npy_bytes(1, header, &f64s_le(&M)), "take.npy").unwrap();
    assert_eq!(a.shape, vec![6]);
}

#[test]
fn reads_big_endian_and_f4_and_versions_2_and_3() {
    let be: Vec<u8> = M.iter().flat_map(|v| v.to_be_bytes()).collect();
    let a = npy::from_slice(
        &npy_bytes(
            2,
            "{'descr': '>f8', 'fortran_order': False, 'shape': (2, 3), }",
            &be,
        ),
        "take.npy",
    )
    .unwrap();
    assert_eq!(a.data, NpyData::Float(M.to_vec()));

    let f4: Vec<u8> = M.iter().flat_map(|v| (*v as f32).to_le_bytes()).collect();
    let a = npy::from_slice(
        &npy_bytes(
            3,
            "{'descr': '<f4', 'fortran_order': False, 'shape': (6,), }",
            &f4,
        ),
        "take.npy",
    )
    .unwrap();
    assert_eq!(a.data, NpyData::Float(M.to_vec()));

    let f4be: Vec<u8> = M.iter().flat_map(|v| (*v as f32).to_be_bytes()).collect();
    let a = npy::from_slice(
        &npy_bytes(
            1,
            "{'descr': '>f4', 'fortran_order': False, 'shape': (3, 2), }",
            &f4be,
        ),
        "take.npy",
    )
    .unwrap();
    assert_eq!(a.data, NpyData::Float(M.to_vec()));
}

#[test]
fn fortran_order_comes_out_row_major() {
    // Column-major storage of [[1, 2, 3], [4, 5, 6]].
    let stored = [1.0, 4.0, 2.0, 5.0, 3.0, 6.0];
    let bytes = npy_bytes(
        1,
        "{'descr': '<f8', 'fortran_order': True, 'shape': (2, 3), }",
        &f64s_le(&stored),
    );
    let m = npy::from_slice(&bytes, "take.npy")
        .unwrap()
        .into_matrix("take.npy")
        .unwrap();
    assert_eq!(m.data, M);

    // Three dimensions: element [i][j][k] = 100i + 10j + k, stored with i fastest.
    let shape = [2usize, 3, 4];
    let mut stored = Vec::new();
    for k in 0..4 {
        for j in 0..3 {
            for i in 0..2 {
                stored.push((100 * i + 10 * j + k) as f64);
            }
        }
    }
    let bytes = npy_bytes(
        1,
        "{'descr': '<f8', 'fortran_order': True, 'shape': (2, 3, 4), }",
        &f64s_le(&stored),
    );
    let a = npy::from_slice(&bytes, "take.npy").unwrap();
    assert_eq!(a.shape, shape);
    let NpyData::Float(d) = a.data else {
        panic!("floats")
    };
    assert_eq!(d[0], 0.0);
    assert_eq!(d[1], 1.0);
    assert_eq!(d[4], 10.0);
    assert_eq!(d[12], 100.0);
    assert_eq!(d[23], 123.0);
}

fn utf32(s: &str, width: usize, big: bool) -> Vec<u8> {
    let mut out = Vec::new();
    for i in 0..width {
        let c = s.chars().nth(i).map_or(0, |c| c as u32);
        out.extend(if big {
            c.to_be_bytes()
        } else {
            c.to_le_bytes()
        });
    }
    out
}

#[test]
fn reads_unicode_and_byte_strings() {
    let mut data = utf32("jaw_open", 10, false);
    data.extend(utf32("tongué", 10, false));
    let bytes = npy_bytes(
        1,
        "{'descr': '<U10', 'fortran_order': False, 'shape': (2L,), }",
        &data,
    );
    assert_eq!(
        npy::from_slice(&bytes, "take.npy")
            .unwrap()
            .into_strings("take.npy")
            .unwrap(),
        ["jaw_open", "tongué"]
    );

    let mut data = utf32("ab", 3, true);
    data.extend(utf32("xyz", 3, true));
    let bytes = npy_bytes(
        1,
        "{'descr': '>U3', 'fortran_order': False, 'shape': (2,), }",
        &data,
    );
    assert_eq!(
        npy::from_slice(&bytes, "take.npy")
            .unwrap()
            .into_strings("take.npy")
            .unwrap(),
        ["ab", "xyz"]
    );

    let bytes = npy_bytes(
        1,
        "{'descr': '|S4', 'fortran_order': False, 'shape': (3,), }",
        b"brow\0\0\0\0eye\0",
    );
    assert_eq!(
        npy::from_slice(&bytes, "take.npy")
            .unwrap()
            .into_strings("take.npy")
            .unwrap(),
        ["brow", "", "eye"]
    );
}

#[test]
fn errors_name_the_file_and_problem() {
    let good = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }";
    assert_err(
        npy::from_slice(b"PK\x03\x04 not numpy at all", "take.npy"),
        &["bad magic"],
    );
    assert_err(npy::from_slice(b"\x93NUM", "take.npy"), &["bad magic"]);
    let full = npy_bytes(1, good, &f64s_le(&M));
    assert_err(
        npy::from_slice(&full[..full.len() - 3], "take.npy"),
        &["truncated", "needs 48 bytes", "has 45"],
    );
    assert_err(
        npy::from_slice(&full[..40], "take.npy"),
        &["truncated", "header"],
    );
    let mut v4 = full.clone();
    v4[6] = 4;
    assert_err(
        npy::from_slice(&v4, "take.npy"),
        &["unsupported .npy format version 4.0"],
    );
    let int = npy_bytes(
        1,
        "{'descr': '<i4', 'fortran_order': False, 'shape': (2,), }",
        &[0; 8],
    );
    assert_err(
        npy::from_slice(&int, "take.npy"),
        &["unsupported dtype \"<i4\""],
    );
    let obj = npy_bytes(
        1,
        "{'descr': '|O', 'fortran_order': False, 'shape': (2,), }",
        &[0; 16],
    );
    assert_err(
        npy::from_slice(&obj, "take.npy"),
        &["unsupported dtype \"|O\"", "object arrays"],
    );
    let rec = npy_bytes(
        1,
        "{'descr': [('a', '<f8')], 'fortran_order': False, 'shape': (1,), }",
        &[0; 8],
    );
    assert_err(npy::from_slice(&rec, "take.npy"), &["structured"]);
    let broken = npy_bytes(
        1,
        "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), ",
        &f64s_le(&M),
    );
    assert_err(npy::from_slice(&broken, "take.npy"), &["bad header"]);
    let no_shape = npy_bytes(1, "{'descr': '<f8', 'fortran_order': False}", &f64s_le(&M));
    assert_err(npy::from_slice(&no_shape, "take.npy"), &["no 'shape'"]);
    let three_d = npy_bytes(
        1,
        "{'descr': '<f8', 'fortran_order': False, 'shape': (1, 2, 3), }",
        &f64s_le(&M),
    );
    assert_err(
        npy::from_slice(&three_d, "take.npy")
            .unwrap()
            .into_matrix("take.npy"),
        &["expected a 2-D array"],
    );
    let strings = npy_bytes(
        1,
        "{'descr': '|S2', 'fortran_order': False, 'shape': (1,), }",
        b"ab",
    );
    assert_err(
        npy::from_slice(&strings, "take.npy")
            .unwrap()
            .into_matrix("take.npy"),
        &["holds strings"],
    );
    let huge = npy_bytes(
        1,
        "{'descr': '<f8', 'fortran_order': False, 'shape': (4294967296, 4294967296, 4294967296), }",
        &[],
    );
    assert_err(npy::from_slice(&huge, "take.npy"), &["too large"]);
    assert_err(
        npy::read(&PathBuf::from("/nonexistent/take.npy")),
        &["No such file"],
    );
}

fn facegood() -> Option<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/facegood");
    if dir.join("channel_names.npy").exists() {
        Some(dir)
    } else {
        eprintln!("skipped: no FACEGOOD data at {}", dir.display());
        None
    }
}

#[test]
fn reads_the_real_facegood_arrays() {
    let Some(dir) = facegood() else { return };
    let names = npy::read_strings(&dir.join("channel_names.npy")).unwrap();
    assert_eq!(names.len(), 116);
    assert!(names.iter().any(|n| n == "mouth_funnel_dl"), "{names:?}");
    assert!(names.iter().all(|n| !n.is_empty() && n.is_ascii()));
    let m = npy::read_matrix(&dir.join("1114_2_01.npy")).unwrap();
    assert_eq!((m.rows, m.cols), (3295, 116));
    assert!(m.data.iter().all(|v| (0.0..=1.0).contains(v)));
    assert!(m.data.iter().any(|&v| v > 0.1));
}
