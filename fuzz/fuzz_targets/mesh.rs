//! Mesh files through the conversion `RobotGeometry` uses: the first byte picks the format
//! (0: STL, 1: OBJ, 2: COLLADA, by the value mod 3), the rest is the file's bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;
use std::path::PathBuf;
use std::sync::OnceLock;

/// An empty folder, so that an OBJ's `mtllib` finds nothing beside it.
fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        // The loader catches mesh-loader's own panics and turns them into errors; a panic
        // anywhere else still aborts (libfuzzer-sys aborts on any panic that reaches it).
        std::panic::set_hook(Box::new(|info| eprintln!("panic: {info}")));
        let d = scratch().join(format!("robokeygen-fuzz-mesh-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let Some((&sel, rest)) = data.split_first() else { return };
    let name = ["fuzz-mesh.stl", "fuzz-mesh.obj", "fuzz-mesh.dae"][sel as usize % 3];
    let path = dir().join(name);
    match robokeygen::render::geometry::mesh_from_bytes(rest, &path) {
        Ok(m) => {
            assert!(m.triangles() > 0);
            assert!(m.indices.iter().all(|&i| (i as usize) < m.vertices.len()));
        }
        Err(e) => {
            let msg = format!("{e:#}");
            assert!(msg.contains("fuzz-mesh"), "error does not name the file: {msg}");
        }
    }
});

/// A RAM-backed folder when there is one (the target writes a file per input).
fn scratch() -> PathBuf {
    let shm = PathBuf::from("/dev/shm");
    if shm.is_dir() { shm } else { std::env::temp_dir() }
}
