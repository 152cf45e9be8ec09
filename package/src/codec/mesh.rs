//! The mesh chunk: triangle topology and UVs, shared by every frame of a
//! temporally coherent sequence.
//!
//! Layout: `3 × triangle_count` u32 vertex indices, then
//! `2 × vertex_count` f32 UVs (u, v per vertex), all little-endian:
//! `12 × triangle_count + 8 × vertex_count` bytes.

use glam::Vec2;

use super::{check_len, count_u32};
use crate::PackageError;

/// Triangle topology with one UV per vertex.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshTopology {
    /// Vertex indices, three per triangle, counter-clockwise.
    pub indices: Vec<u32>,
    /// Texture coordinates, one per vertex.
    pub uvs: Vec<Vec2>,
}

impl MeshTopology {
    /// Vertices (UVs) in the mesh.
    #[must_use]
    pub fn vertex_count(&self) -> usize {
        self.uvs.len()
    }

    /// Triangles in the mesh.
    #[must_use]
    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }
}

/// Bytes of a mesh chunk with these counts.
#[must_use]
pub fn mesh_bytes(vertex_count: u32, triangle_count: u32) -> u64 {
    12 * u64::from(triangle_count) + 8 * u64::from(vertex_count)
}

fn check_indices(indices: &[u32], vertex_count: u32) -> Result<(), PackageError> {
    match indices.iter().position(|&i| i >= vertex_count) {
        Some(at) => Err(PackageError::IndexOutOfRange {
            at,
            value: indices[at],
            vertex_count,
        }),
        None => Ok(()),
    }
}

fn check_uvs(uvs: &[Vec2]) -> Result<(), PackageError> {
    match uvs.iter().position(|uv| !uv.is_finite()) {
        Some(index) => Err(PackageError::NonFinite { what: "UV", index }),
        None => Ok(()),
    }
}

/// Encodes topology and UVs. Fails when the index count is not a multiple
/// of three, an index is not below `uvs.len()`, or a UV is not finite.
pub fn encode_mesh(indices: &[u32], uvs: &[Vec2]) -> Result<Vec<u8>, PackageError> {
    let vertex_count = count_u32("vertex count", uvs.len())?;
    if !indices.len().is_multiple_of(3) {
        return Err(PackageError::CodecLength {
            what: "mesh index",
            len: indices.len(),
            expected: (indices.len() / 3 * 3) as u64,
        });
    }
    count_u32("triangle count", indices.len() / 3)?;
    check_indices(indices, vertex_count)?;
    check_uvs(uvs)?;
    let mut out = Vec::with_capacity(4 * indices.len() + 8 * uvs.len());
    for i in indices {
        out.extend_from_slice(&i.to_le_bytes());
    }
    for uv in uvs {
        out.extend_from_slice(&uv.x.to_le_bytes());
        out.extend_from_slice(&uv.y.to_le_bytes());
    }
    Ok(out)
}

/// Decodes a mesh chunk with the manifest's counts, checking its length,
/// that every index names a vertex and that every UV is finite.
pub fn decode_mesh(
    bytes: &[u8],
    vertex_count: u32,
    triangle_count: u32,
) -> Result<MeshTopology, PackageError> {
    check_len("mesh", bytes, mesh_bytes(vertex_count, triangle_count))?;
    let (index_bytes, uv_bytes) = bytes.split_at(12 * triangle_count as usize);
    let indices: Vec<u32> = index_bytes
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    check_indices(&indices, vertex_count)?;
    let uvs: Vec<Vec2> = uv_bytes
        .chunks_exact(8)
        .map(|b| {
            Vec2::new(
                f32::from_le_bytes([b[0], b[1], b[2], b[3]]),
                f32::from_le_bytes([b[4], b[5], b[6], b[7]]),
            )
        })
        .collect();
    check_uvs(&uvs)?;
    Ok(MeshTopology { indices, uvs })
}

/// Bytes of a vertex sources chunk (format version 2) for this many
/// (seam-split) vertices: one u32 each.
#[must_use]
pub fn sources_bytes(vertex_count: u32) -> u64 {
    4 * u64::from(vertex_count)
}

/// Encodes the vertex sources chunk: for each vertex of the mesh chunk, the
/// welded ("source") vertex it is a copy of. A UV seam splits one surface
/// point into several vertices with the same position and normal; version-2
/// packages store positions once per source vertex and normals not at all.
pub fn encode_sources(sources: &[u32], source_count: u32) -> Result<Vec<u8>, PackageError> {
    count_u32("vertex count", sources.len())?;
    check_sources(sources, source_count)?;
    Ok(sources.iter().flat_map(|s| s.to_le_bytes()).collect())
}

fn check_sources(sources: &[u32], source_count: u32) -> Result<(), PackageError> {
    match sources.iter().position(|&s| s >= source_count) {
        Some(at) => Err(PackageError::VertexSources(format!(
            "vertex {at} names source {}, not below the source count {source_count}",
            sources[at]
        ))),
        None => Ok(()),
    }
}

/// Decodes a vertex sources chunk, checking its length against
/// `vertex_count` and every entry against `source_count`.
pub fn decode_sources(
    bytes: &[u8],
    vertex_count: u32,
    source_count: u32,
) -> Result<Vec<u32>, PackageError> {
    check_len("vertex sources", bytes, sources_bytes(vertex_count))?;
    let sources: Vec<u32> = bytes
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    check_sources(&sources, source_count)?;
    Ok(sources)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn quad_round_trip_and_layout() {
        let indices = [0, 1, 2, 0, 2, 3];
        let uvs = [
            Vec2::new(0.0, 0.0),
            Vec2::new(1.0, 0.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(0.0, 1.0),
        ];
        let bytes = encode_mesh(&indices, &uvs).expect("valid");
        assert_eq!(bytes.len() as u64, mesh_bytes(4, 2));
        assert_eq!(bytes.len(), 2 * 12 + 4 * 8);
        assert_eq!(&bytes[4..8], &1u32.to_le_bytes());
        assert_eq!(&bytes[24 + 8..24 + 12], &1.0f32.to_le_bytes());
        let mesh = decode_mesh(&bytes, 4, 2).expect("decodes");
        assert_eq!(mesh.indices, indices);
        assert_eq!(mesh.uvs, uvs);
        assert_eq!((mesh.vertex_count(), mesh.triangle_count()), (4, 2));
    }

    #[test]
    fn rejects_bad_input() {
        let uvs = [Vec2::ZERO; 3];
        assert!(matches!(
            encode_mesh(&[0, 1], &uvs),
            Err(PackageError::CodecLength { .. })
        ));
        assert!(matches!(
            encode_mesh(&[0, 1, 3], &uvs),
            Err(PackageError::IndexOutOfRange {
                at: 2,
                value: 3,
                vertex_count: 3
            })
        ));
        assert!(matches!(
            encode_mesh(
                &[0, 1, 2],
                &[Vec2::ZERO, Vec2::ZERO, Vec2::new(f32::NAN, 0.0)]
            ),
            Err(PackageError::NonFinite {
                what: "UV",
                index: 2
            })
        ));
        let good = encode_mesh(&[0, 1, 2], &uvs).expect("valid");
        assert!(matches!(
            decode_mesh(&good, 3, 2),
            Err(PackageError::CodecLength { expected: 48, .. })
        ));
        assert!(matches!(
            decode_mesh(&good[..good.len() - 1], 3, 1),
            Err(PackageError::CodecLength { .. })
        ));
        // Decoding with fewer vertices than the indices name.
        let two = encode_mesh(&[0, 1, 2, 0, 0, 0], &uvs).expect("valid");
        let shrunk = &two[..two.len() - 8];
        assert!(matches!(
            decode_mesh(shrunk, 2, 2),
            Err(PackageError::IndexOutOfRange {
                value: 2,
                vertex_count: 2,
                ..
            })
        ));
    }

    proptest! {
        #[test]
        fn round_trip_is_exact(
            uvs in prop::collection::vec((-4.0f32..4.0, -4.0f32..4.0), 1..64),
            tris in prop::collection::vec((any::<u32>(), any::<u32>(), any::<u32>()), 0..64),
        ) {
            let n = uvs.len() as u32;
            let uvs: Vec<Vec2> = uvs.into_iter().map(|(u, v)| Vec2::new(u, v)).collect();
            let indices: Vec<u32> = tris.iter().flat_map(|&(a, b, c)| [a % n, b % n, c % n]).collect();
            let bytes = encode_mesh(&indices, &uvs).expect("valid");
            prop_assert_eq!(bytes.len() as u64, mesh_bytes(n, tris.len() as u32));
            let mesh = decode_mesh(&bytes, n, tris.len() as u32).expect("decodes");
            prop_assert_eq!(mesh.indices, indices);
            prop_assert_eq!(mesh.uvs, uvs);
        }
    }

    #[test]
    fn sources_round_trip_and_refuse_out_of_range() {
        let b = encode_sources(&[0, 1, 1, 2], 3).expect("valid");
        assert_eq!(b.len() as u64, sources_bytes(4));
        assert_eq!(&b[8..12], &1u32.to_le_bytes());
        assert_eq!(decode_sources(&b, 4, 3).expect("decodes"), [0, 1, 1, 2]);
        assert!(encode_sources(&[0, 3], 3).is_err());
        assert!(decode_sources(&b, 4, 2).is_err(), "2 is not below 2");
        assert!(decode_sources(&b, 3, 3).is_err(), "length");
    }
}
