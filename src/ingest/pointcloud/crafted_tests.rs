//! Crafted headers (huge counts and lengths) are refused with their place before the decoders
//! allocate anything from them.

use super::{e57_format, las_format};
use std::path::{Path, PathBuf};

fn fixture(rel: &str) -> Vec<u8> {
    std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("fixtures/scans/bonsai")
            .join(rel),
    )
    .unwrap()
}

fn patched(dir: &Path, name: &str, mut bytes: Vec<u8>, at: usize, value: &[u8]) -> PathBuf {
    bytes[at..at + value.len()].copy_from_slice(value);
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn an_e57_header_claiming_a_huge_xml_section_or_page_is_refused_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let e57 = fixture("t00/bonsai_t00.e57");
    for (at, value, place, says) in [
        // A 2 GB XML section, and one that wraps past the end of the address space.
        (
            32,
            (2u64 << 30).to_le_bytes(),
            "byte 24",
            "runs past the end",
        ),
        (32, u64::MAX.to_le_bytes(), "byte 24", "runs past the end"),
        (24, u64::MAX.to_le_bytes(), "byte 24", "runs past the end"),
        // The crate allocates a page of the size the header gives.
        (40, (1u64 << 40).to_le_bytes(), "byte 40", "page size"),
    ] {
        let path = patched(dir.path(), "crafted.e57", e57.clone(), at, &value);
        let e = e57_format::open(&path).err().expect("refused");
        assert_eq!(e.place, place, "{e}");
        assert!(e.message.contains(says), "{e}");
        assert!(e.path.ends_with("crafted.e57"), "{e}");
    }
    // The fixture itself opens.
    let path = patched(dir.path(), "good.e57", e57, 0, b"ASTM-E57");
    e57_format::open(&path).expect("the fixture opens");
}

#[test]
fn a_las_header_claiming_billions_of_points_is_refused_as_truncated() {
    let dir = tempfile::tempdir().unwrap();
    // LAS 1.2: the point count is a u32 at byte 107 (4.3 billion points of 26 bytes claimed).
    let path = patched(
        dir.path(),
        "crafted.las",
        fixture("t03/bonsai_t03.las"),
        107,
        &u32::MAX.to_le_bytes(),
    );
    let e = las_format::open(&path).err().expect("refused");
    assert!(
        e.message.contains("truncated") && e.message.contains("4294967295"),
        "{e}"
    );
    assert!(e.place.starts_with("byte "), "{e}");
}
