//! Fewer triangles for training renders. lavapipe's cost is per triangle (vertex stage and
//! setup on one core per device), and the Panda's visuals have 134,924 of them, most on
//! fillets and bolt heads a 640 x 480 image cannot show. meshoptimizer's quadric edge
//! collapse (the `meshopt` crate; a well-kept library, so not written here) takes the mesh
//! to a triangle budget while keeping its silhouette; how much that changes a rendered
//! mask and the keypoints' visibility labels is measured by `experiments render`.
//!
//! Test sets keep the full meshes; `synth --triangles N` uses this for training sets.

use super::geometry::{TriMesh, Vertex};
use super::RobotGeometry;

/// `mesh` with at most about `budget` triangles (the whole mesh when it has fewer).
/// Each slot (link) is simplified on its own, with a share of the budget in proportion to
/// its triangles, so no collapse joins two links. Vertices keep their attributes (normal,
/// colour, slot): a collapse only moves indices onto an existing vertex. The Panda's
/// meshes repeat each position once per face normal, so every edge is an attribute seam;
/// meshoptimizer's permissive mode collapses across seams, which is what lets it
/// simplify them at all (without it 134,924 triangles only went to 134,670).
pub fn simplify_mesh(mesh: &TriMesh, budget: usize) -> TriMesh {
    let total = mesh.triangles();
    if total <= budget {
        return mesh.clone();
    }
    let mut by_slot: std::collections::BTreeMap<u32, Vec<u32>> = Default::default();
    for tri in mesh.indices.chunks_exact(3) {
        by_slot.entry(mesh.vertices[tri[0] as usize].slot).or_default().extend_from_slice(tri);
    }
    let positions: Vec<[f32; 3]> = mesh.vertices.iter().map(|v| v.pos).collect();
    let mut kept = Vec::new();
    for indices in by_slot.values() {
        let share = (budget as f64 * (indices.len() / 3) as f64 / total as f64).round().max(1.0) as usize;
        // Sparse: the indices are a subset of the vertex buffer (one slot's); target_error
        // 1.0 (relative to the slot's extent): the budget, not an error bound, stops it.
        let options = meshopt::SimplifyOptions::Permissive | meshopt::SimplifyOptions::Sparse;
        kept.extend(meshopt::simplify_decoder(indices, &positions, share * 3, 1.0, options, None));
    }
    compact(&mesh.vertices, &kept)
}

/// Only the vertices `indices` uses, renumbered in order of first use.
fn compact(vertices: &[Vertex], indices: &[u32]) -> TriMesh {
    let mut new_index = vec![u32::MAX; vertices.len()];
    let mut out = TriMesh::default();
    for &i in indices {
        let slot = &mut new_index[i as usize];
        if *slot == u32::MAX {
            *slot = out.vertices.len() as u32;
            out.vertices.push(vertices[i as usize]);
        }
        out.indices.push(*slot);
    }
    out
}

impl RobotGeometry {
    /// The same robot with its visuals simplified to about `budget` triangles in all.
    pub fn simplified(&self, budget: usize) -> RobotGeometry {
        RobotGeometry { mesh: simplify_mesh(&self.mesh, budget), ..self.clone() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::render::geometry::{shape_mesh, unit_sphere};
    use glam::DAffine3;

    #[test]
    fn a_sphere_keeps_its_size_at_a_tenth_of_its_triangles() {
        let full = shape_mesh(&unit_sphere(32, 64), &DAffine3::IDENTITY, [0.5; 3], 3);
        let small = simplify_mesh(&full, full.triangles() / 10);
        assert!(small.triangles() <= full.triangles() / 10 && small.triangles() > full.triangles() / 20, "{} of {}", small.triangles(), full.triangles());
        // every vertex still on the unit sphere: collapses keep existing vertices
        for v in &small.vertices {
            let r = (v.pos[0].powi(2) + v.pos[1].powi(2) + v.pos[2].powi(2)).sqrt();
            assert!((r - 1.0).abs() < 1e-5, "radius {r}");
            assert_eq!(v.slot, 3);
        }
        assert!(small.indices.iter().all(|&i| (i as usize) < small.vertices.len()));
    }

    #[test]
    fn a_mesh_under_budget_is_unchanged() {
        let full = shape_mesh(&unit_sphere(8, 16), &DAffine3::IDENTITY, [0.5; 3], 0);
        let same = simplify_mesh(&full, full.triangles());
        assert_eq!(same.indices, full.indices);
        assert_eq!(same.vertices, full.vertices);
    }
}
