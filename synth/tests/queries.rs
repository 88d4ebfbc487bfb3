//! Query lists (hloc's `queries_with_intrinsics.txt`): cameras against hand-computed
//! intrinsics at the files' sizes, names relative to the list, no pose, and bad lines named.

mod common;

use common::{solid_png, TempDir};
use glam::DMat4;
use synth::dataset::queries::read_queries;

/// Two queries: `a.png` 64x48 (its camera's 128x96 halved) and `phone/b.png` at its camera's size.
fn fixture(dir: &std::path::Path, list: &str) -> std::path::PathBuf {
    std::fs::write(dir.join("a.png"), solid_png(64, 48, [1, 2, 3])).unwrap();
    std::fs::create_dir_all(dir.join("phone")).unwrap();
    std::fs::write(dir.join("phone/b.png"), solid_png(40, 30, [4, 5, 6])).unwrap();
    let path = dir.join("queries.txt");
    std::fs::write(&path, list).unwrap();
    path
}

const LIST: &str = "# NAME MODEL WIDTH HEIGHT PARAMS[]\n\
a.png PINHOLE 128 96 100 110 64 48\n\
\n\
phone/b.png SIMPLE_RADIAL 40 30 35 20 15 0\n";

#[test]
fn queries_carry_their_cameras_at_the_files_sizes_and_no_pose() {
    let dir = TempDir::new("queries");
    let q = read_queries(&fixture(dir.path(), LIST)).unwrap();
    assert_eq!(q.len(), 2);
    let c = q[0].camera;
    assert_eq!((q[0].name.as_str(), c.fx, c.fy, c.cx, c.cy, c.width, c.height), ("a.png", 50.0, 55.0, 32.0, 24.0, 64, 48));
    assert_eq!((q[0].image.clone(), q[0].sequence.as_str()), (dir.path().join("a.png"), "queries"));
    let c = q[1].camera;
    assert_eq!((q[1].name.as_str(), c.fx, c.fy, c.cx, c.cy, c.width, c.height), ("phone/b.png", 35.0, 35.0, 20.0, 15.0, 40, 30));
    assert_eq!(q[1].sequence, "phone");
    assert!(q.iter().all(|f| f.camera.c2w == DMat4::IDENTITY && f.depth.is_none()));
    assert_eq!(q[1].load_rgb().unwrap().get_pixel(0, 0).0, [4, 5, 6]);
}

#[test]
fn bad_query_lists_are_named() {
    let bad = |tag: &str, list: &str| {
        let dir = TempDir::new(tag);
        read_queries(&fixture(dir.path(), list)).unwrap_err().to_string()
    };
    let e = bad("q-model", "a.png PINHOLE_X 128 96 100 110 64 48\n");
    assert!(e.contains("queries.txt: line 1") && e.contains("PINHOLE_X"), "{e}");
    let e = bad("q-distorted", "a.png SIMPLE_RADIAL 128 96 100 64 48 0.1\n");
    assert!(e.contains("line 1") && e.contains("image_undistorter"), "{e}");
    let e = bad("q-params", "a.png PINHOLE 128 96 100 110 64\n");
    assert!(e.contains("takes 4 parameters, found 3"), "{e}");
    let e = bad("q-nan", "a.png PINHOLE 128 96 NaN 110 64 48\n");
    assert!(e.contains("line 1") && e.contains("non-finite"), "{e}");
    let e = bad("q-size", "a.png PINHOLE 0 96 100 110 64 48\n");
    assert!(e.contains("0x96 is outside"), "{e}");
    let e = bad("q-short", "a.png PINHOLE\n");
    assert!(e.contains("found 2 fields"), "{e}");
    let e = bad("q-missing", "c.png PINHOLE 128 96 100 110 64 48\n");
    assert!(e.contains("line 1") && e.contains("c.png"), "{e}");
    let e = bad("q-escape", "../a.png PINHOLE 128 96 100 110 64 48\n");
    assert!(e.contains("leaves the list's folder"), "{e}");
    let e = bad("q-twice", "a.png PINHOLE 128 96 100 110 64 48\na.png PINHOLE 128 96 100 110 64 48\n");
    assert!(e.contains("line 2") && e.contains("listed twice"), "{e}");
    let e = bad("q-aspect", "a.png PINHOLE 96 128 100 110 48 64\n");
    assert!(e.contains("line 1") && e.contains("a.png") && e.contains("another aspect ratio"), "{e}");
    let e = bad("q-empty", "# nothing\n");
    assert!(e.contains("lists no query image"), "{e}");
    let dir = TempDir::new("q-nofile");
    let e = read_queries(&dir.path().join("none.txt")).unwrap_err().to_string();
    assert!(e.contains("none.txt"), "{e}");
}
