//! The inner and outer surfaces of a step's SEPFs as triangle meshes in the
//! body frame, so a viewer shows what the filter reacts to: a point inside
//! an outer surface pushes, one inside an inner surface pushes in full
//! (docs/specification.md, "Inner and outer surfaces").

use glam::Vec3;
use sepf::geometry::{Sepf, SuperEllipsoid};

/// Rings from the SEPF's front (`+d`) to its back, and vertices per ring.
/// 10 x 20 keeps a surface near 200 vertices (about 5 kB as protobuf):
/// four surfaces at 10 Hz are a few hundred kB/s to a viewer.
pub const RINGS: usize = 10;
/// Vertices around each ring.
pub const SEGMENTS: usize = 20;

/// One surface as a mesh: `vertices` in the body frame, m; `indices` three
/// per triangle, into `vertices`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Mesh {
    /// Vertex positions, body FLU, m.
    pub vertices: Vec<Vec3>,
    /// Triangles, counter-clockwise seen from outside.
    pub indices: Vec<u32>,
}

/// The mesh of `surface` (one of `sepf`'s super-ellipsoids) with exponent
/// `n`: vertices along directions on a latitude-longitude grid around the
/// SEPF's axis, each at `R(u)` from the centre.
pub fn surface_mesh(sepf: &Sepf, surface: &SuperEllipsoid, n: f32) -> Mesh {
    let mut mesh = Mesh::default();
    let point = |local: Vec3| sepf.frame.to_body(local * surface.radius(n, local));
    // The two poles, then the rings between them.
    mesh.vertices.push(point(Vec3::X));
    for ring in 1..RINGS {
        let theta = std::f32::consts::PI * ring as f32 / RINGS as f32;
        let (sin_t, cos_t) = theta.sin_cos();
        for seg in 0..SEGMENTS {
            let phi = std::f32::consts::TAU * seg as f32 / SEGMENTS as f32;
            let (sin_p, cos_p) = phi.sin_cos();
            mesh.vertices
                .push(point(Vec3::new(cos_t, sin_t * cos_p, sin_t * sin_p)));
        }
    }
    mesh.vertices.push(point(-Vec3::X));
    let back = (mesh.vertices.len() - 1) as u32;
    let at = |ring: usize, seg: usize| (1 + (ring - 1) * SEGMENTS + seg % SEGMENTS) as u32;
    for seg in 0..SEGMENTS {
        mesh.indices.extend([0, at(1, seg), at(1, seg + 1)]);
        mesh.indices
            .extend([back, at(RINGS - 1, seg + 1), at(RINGS - 1, seg)]);
    }
    for ring in 1..RINGS - 1 {
        for seg in 0..SEGMENTS {
            let (a, b) = (at(ring, seg), at(ring, seg + 1));
            let (c, d) = (at(ring + 1, seg), at(ring + 1, seg + 1));
            mesh.indices.extend([a, c, d, a, d, b]);
        }
    }
    mesh
}

#[cfg(test)]
mod tests {
    use super::*;
    use sepf::Params;
    use sepf::StepSetup;

    #[test]
    fn every_vertex_lies_on_its_surface_and_the_mesh_is_closed() {
        let params = Params::default();
        let setup = StepSetup::new(&params, Vec3::new(0.5, 0.2, 0.0), Vec3::new(1.0, 0.0, 0.3));
        let mut checked = 0;
        for sepf in setup.sepfs() {
            for surface in [&sepf.inner, &sepf.outer] {
                let mesh = surface_mesh(sepf, surface, params.n);
                assert_eq!(mesh.vertices.len(), 2 + (RINGS - 1) * SEGMENTS);
                for v in &mesh.vertices {
                    let local = sepf.frame.to_local(*v);
                    let r = local.length();
                    let on = surface.radius(params.n, local / r);
                    assert!((r - on).abs() < 1e-3 * on, "{r} vs {on}");
                }
                // Closed: every edge is shared by exactly two triangles.
                let mut edges = std::collections::HashMap::new();
                for t in mesh.indices.chunks_exact(3) {
                    for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                        *edges.entry((a.min(b), a.max(b))).or_insert(0) += 1;
                    }
                }
                assert!(edges.values().all(|&c| c == 2));
                checked += 1;
            }
        }
        assert_eq!(checked, 4, "command and motion SEPF, inner and outer");
    }

    #[test]
    fn the_front_reaches_further_than_the_back_along_the_axis() {
        let params = Params::default();
        let setup = StepSetup::new(&params, Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0));
        let sepf = setup.command.unwrap();
        let mesh = surface_mesh(&sepf, &sepf.outer, params.n);
        let front = mesh.vertices[0];
        let back = *mesh.vertices.last().unwrap();
        assert!((front.x - sepf.outer.a_front).abs() < 1e-4);
        assert!((back.x + sepf.outer.a_back).abs() < 1e-4);
        assert!(front.x > -back.x);
    }
}
