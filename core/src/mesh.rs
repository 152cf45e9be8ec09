//! Temporally coherent triangle meshes: one [`Topology`] (faces and texture
//! coordinates) shared by every frame, plus per-frame vertex positions.
//!
//! The OBJ reader accepts the subset the capture format uses (`v`, `vt`,
//! `f v/vt` or `f v/vt/vn`, triangles only) and rejects everything it cannot
//! represent with an error naming the line.

use std::io::Write;

use glam::{Vec2, Vec3};
use thiserror::Error;

/// Why an OBJ file or a frame's mesh was rejected.
#[derive(Debug, Error, PartialEq)]
pub enum MeshError {
    /// A line could not be parsed.
    #[error("line {line}: {message}")]
    Syntax {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A face has more or fewer than three corners.
    #[error("line {line}: face has {corners} corners; only triangles are supported")]
    NotTriangle {
        /// 1-based line number.
        line: usize,
        /// Corner count found.
        corners: usize,
    },
    /// A face refers to a vertex or texture coordinate that does not exist.
    #[error("line {line}: {kind} index {index} out of range (1..={count})")]
    IndexOutOfRange {
        /// 1-based line number.
        line: usize,
        /// `"vertex"` or `"texture coordinate"`.
        kind: &'static str,
        /// The index as written (1-based, negatives resolved).
        index: i64,
        /// How many exist.
        count: usize,
    },
    /// A face corner has no texture coordinate.
    #[error("line {line}: face corner without a texture coordinate (need `f v/vt`)")]
    MissingUv {
        /// 1-based line number.
        line: usize,
    },
    /// The file holds no faces.
    #[error("no faces")]
    Empty,
    /// The frame's topology differs from the sequence's first frame.
    #[error("topology differs from the first frame: {0}")]
    TopologyMismatch(String),
}

/// Faces and texture coordinates, identical in every frame of a sequence.
#[derive(Debug, Clone, PartialEq)]
pub struct Topology {
    /// Number of vertex positions per frame.
    pub vertex_count: usize,
    /// Triangles as indices into the positions.
    pub tris: Vec<[u32; 3]>,
    /// Texture coordinates (OBJ convention: v up).
    pub uvs: Vec<Vec2>,
    /// Triangles as indices into `uvs`, corner for corner with `tris`.
    pub tri_uvs: Vec<[u32; 3]>,
}

impl Topology {
    /// Checks that `other` is the same topology; names the first difference.
    pub fn check_same(&self, other: &Topology) -> Result<(), MeshError> {
        let diff = |what: &str, a: usize, b: usize| {
            Err(MeshError::TopologyMismatch(format!(
                "{what}: first frame has {a}, this frame {b}"
            )))
        };
        if self.vertex_count != other.vertex_count {
            return diff("vertex count", self.vertex_count, other.vertex_count);
        }
        if self.uvs.len() != other.uvs.len() {
            return diff("texture coordinate count", self.uvs.len(), other.uvs.len());
        }
        if self.tris.len() != other.tris.len() {
            return diff("face count", self.tris.len(), other.tris.len());
        }
        if let Some(i) = (0..self.tris.len())
            .find(|&i| self.tris[i] != other.tris[i] || self.tri_uvs[i] != other.tri_uvs[i])
        {
            return Err(MeshError::TopologyMismatch(format!(
                "face {} differs ({:?} vs {:?})",
                i + 1,
                self.tris[i],
                other.tris[i]
            )));
        }
        // UVs may be rewritten with rounding; a visible change is a different mapping.
        if let Some(i) =
            (0..self.uvs.len()).find(|&i| (self.uvs[i] - other.uvs[i]).abs().max_element() > 1e-5)
        {
            return Err(MeshError::TopologyMismatch(format!(
                "texture coordinate {} differs ({} vs {})",
                i + 1,
                self.uvs[i],
                other.uvs[i]
            )));
        }
        Ok(())
    }
}

/// One parsed OBJ file.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjMesh {
    /// Vertex positions.
    pub positions: Vec<Vec3>,
    /// Faces and texture coordinates.
    pub topology: Topology,
}

fn parse_floats<const N: usize>(line: usize, rest: &str) -> Result<[f32; N], MeshError> {
    let mut out = [0.0; N];
    let mut it = rest.split_ascii_whitespace();
    for (k, o) in out.iter_mut().enumerate() {
        let Some(tok) = it.next() else {
            return Err(MeshError::Syntax {
                line,
                message: format!("expected {N} numbers, found {k}"),
            });
        };
        let v: f32 = tok.parse().map_err(|_| MeshError::Syntax {
            line,
            message: format!("`{tok}` is not a number"),
        })?;
        if !v.is_finite() {
            return Err(MeshError::Syntax {
                line,
                message: format!("`{tok}` is not finite"),
            });
        }
        *o = v;
    }
    Ok(out)
}

fn resolve(line: usize, kind: &'static str, tok: &str, count: usize) -> Result<u32, MeshError> {
    let i: i64 = tok.parse().map_err(|_| MeshError::Syntax {
        line,
        message: format!("`{tok}` is not an index"),
    })?;
    // OBJ indices are 1-based; negative ones count back from the last element so far.
    let idx = if i < 0 { count as i64 + i + 1 } else { i };
    if idx < 1 || idx > count as i64 {
        return Err(MeshError::IndexOutOfRange {
            line,
            kind,
            index: idx,
            count,
        });
    }
    Ok((idx - 1) as u32)
}

/// Parses the OBJ subset of the capture format.
pub fn parse_obj(text: &str) -> Result<ObjMesh, MeshError> {
    let mut positions = Vec::new();
    let mut uvs = Vec::new();
    let mut tris = Vec::new();
    let mut tri_uvs = Vec::new();
    for (n, raw) in text.lines().enumerate() {
        let line = n + 1;
        let l = raw.trim();
        let (key, rest) = l.split_once(char::is_whitespace).unwrap_or((l, ""));
        match key {
            "v" => positions.push(Vec3::from_array(parse_floats::<3>(line, rest)?)),
            "vt" => uvs.push(Vec2::from_array(parse_floats::<2>(line, rest)?)),
            "f" => {
                let corners: Vec<&str> = rest.split_ascii_whitespace().collect();
                if corners.len() != 3 {
                    return Err(MeshError::NotTriangle {
                        line,
                        corners: corners.len(),
                    });
                }
                let mut t = [0u32; 3];
                let mut tu = [0u32; 3];
                for (k, c) in corners.iter().enumerate() {
                    let mut parts = c.split('/');
                    let v = parts.next().unwrap_or("");
                    let vt = parts.next().unwrap_or("");
                    if vt.is_empty() {
                        return Err(MeshError::MissingUv { line });
                    }
                    t[k] = resolve(line, "vertex", v, positions.len())?;
                    tu[k] = resolve(line, "texture coordinate", vt, uvs.len())?;
                }
                tris.push(t);
                tri_uvs.push(tu);
            }
            _ => {} // comments, normals, groups, materials: not needed
        }
    }
    if tris.is_empty() {
        return Err(MeshError::Empty);
    }
    Ok(ObjMesh {
        topology: Topology {
            vertex_count: positions.len(),
            tris,
            uvs,
            tri_uvs,
        },
        positions,
    })
}

/// Writes positions and topology as an OBJ (`f v/vt`).
pub fn write_obj(
    w: &mut impl Write,
    header: &str,
    positions: &[Vec3],
    topo: &Topology,
) -> std::io::Result<()> {
    for h in header.lines() {
        writeln!(w, "# {h}")?;
    }
    for p in positions {
        writeln!(w, "v {:.6} {:.6} {:.6}", p.x, p.y, p.z)?;
    }
    for t in &topo.uvs {
        writeln!(w, "vt {:.6} {:.6}", t.x, t.y)?;
    }
    for (t, tu) in topo.tris.iter().zip(&topo.tri_uvs) {
        writeln!(
            w,
            "f {}/{} {}/{} {}/{}",
            t[0] + 1,
            tu[0] + 1,
            t[1] + 1,
            tu[1] + 1,
            t[2] + 1,
            tu[2] + 1
        )?;
    }
    Ok(())
}

/// Area-weighted vertex normals. Vertices that only touch degenerate
/// triangles get a zero normal, which downstream code treats as "no
/// orientation" (score zero), never as NaN.
#[must_use]
pub fn vertex_normals(positions: &[Vec3], tris: &[[u32; 3]]) -> Vec<Vec3> {
    let mut acc = vec![Vec3::ZERO; positions.len()];
    for t in tris {
        let [a, b, c] = t.map(|i| positions.get(i as usize).copied().unwrap_or(Vec3::ZERO));
        // The cross product's length is twice the area: area weighting for free.
        let n = (b - a).cross(c - a);
        if n.is_finite() {
            for &i in t {
                if let Some(s) = acc.get_mut(i as usize) {
                    *s += n;
                }
            }
        }
    }
    acc.into_iter().map(Vec3::normalize_or_zero).collect()
}

/// Per triangle: does it belong to an open piece of surface? A connected
/// component (triangles joined by shared edges) is open when some edge of it
/// is used by one triangle only, or by more than two. Open pieces (a wing,
/// a cloak) can be seen from both sides; closed ones only from outside.
#[must_use]
pub fn open_triangles(tris: &[[u32; 3]]) -> Vec<bool> {
    use std::collections::HashMap;
    let mut parent: Vec<usize> = (0..tris.len()).collect();
    fn find(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    let mut edges: HashMap<(u32, u32), (usize, u32)> = HashMap::with_capacity(tris.len() * 3 / 2);
    for (t, tri) in tris.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            let key = (a.min(b), a.max(b));
            let e = edges.entry(key).or_insert((t, 0));
            e.1 += 1;
            let (ra, rb) = (find(&mut parent, e.0), find(&mut parent, t));
            parent[ra] = rb;
        }
    }
    let mut open_root = vec![false; tris.len()];
    for &(t, count) in edges.values() {
        if count != 2 {
            let r = find(&mut parent, t);
            open_root[r] = true;
        }
    }
    (0..tris.len())
        .map(|t| open_root[find(&mut parent, t)])
        .collect()
}

/// The UV chart of every triangle: triangles that share a texture
/// coordinate index lie in one chart (a connected piece of the atlas);
/// charts are numbered from 0 in order of their first triangle.
#[must_use]
pub fn uv_charts(tri_uvs: &[[u32; 3]]) -> Vec<u32> {
    let n = tri_uvs
        .iter()
        .flatten()
        .map(|&i| i as usize + 1)
        .max()
        .unwrap_or(0);
    // Union-find over texture coordinates, with path halving.
    let mut parent: Vec<usize> = (0..n).collect();
    fn root(parent: &mut [usize], mut i: usize) -> usize {
        while parent[i] != i {
            parent[i] = parent[parent[i]];
            i = parent[i];
        }
        i
    }
    for t in tri_uvs {
        let a = root(&mut parent, t[0] as usize);
        for &v in &t[1..] {
            let b = root(&mut parent, v as usize);
            parent[b] = a;
        }
    }
    let mut ids = vec![u32::MAX; n];
    let mut next = 0;
    tri_uvs
        .iter()
        .map(|t| {
            let r = root(&mut parent, t[0] as usize);
            if ids[r] == u32::MAX {
                ids[r] = next;
                next += 1;
            }
            ids[r]
        })
        .collect()
}

/// Centroid of the positions (zero for an empty slice).
#[must_use]
pub fn centroid(positions: &[Vec3]) -> Vec3 {
    if positions.is_empty() {
        return Vec3::ZERO;
    }
    positions.iter().copied().sum::<Vec3>() / positions.len() as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn charts_are_the_pieces_that_share_texture_coordinates() {
        // Two triangles sharing an edge in UV, one apart, one joined to the
        // first through a single shared coordinate.
        let tri_uvs = [[0, 1, 2], [2, 1, 3], [4, 5, 6], [3, 7, 8]];
        assert_eq!(uv_charts(&tri_uvs), vec![0, 0, 1, 0]);
        assert!(uv_charts(&[]).is_empty());
    }

    const QUAD: &str = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n\
                        f 1/1 2/2 3/3\nf 1/1 3/3/1 -1/-1\n";

    #[test]
    fn parses_quad() {
        let m = parse_obj(QUAD).expect("valid");
        assert_eq!(m.positions.len(), 4);
        assert_eq!(m.topology.tris, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.topology.tri_uvs, vec![[0, 1, 2], [0, 2, 3]]);
        let n = vertex_normals(&m.positions, &m.topology.tris);
        assert!(n.iter().all(|n| (*n - Vec3::Z).length() < 1e-6));
    }

    #[test]
    fn errors_name_the_line() {
        let e =
            parse_obj("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1 1/1\n").expect_err("quad");
        assert_eq!(
            e,
            MeshError::NotTriangle {
                line: 5,
                corners: 4
            }
        );
        let e = parse_obj("v 0 0 0\nvt 0 0\nf 1/1 2/1 1/1\n").expect_err("range");
        assert_eq!(
            e,
            MeshError::IndexOutOfRange {
                line: 3,
                kind: "vertex",
                index: 2,
                count: 1
            }
        );
        let e = parse_obj("v 0 0 x\n").expect_err("syntax");
        assert!(e.to_string().contains("line 1"), "{e}");
        assert_eq!(
            parse_obj("v 0 0 0\nvt 0 0\nf 1 1 1\n"),
            Err(MeshError::MissingUv { line: 3 })
        );
        assert_eq!(parse_obj("v 0 0 0\n"), Err(MeshError::Empty));
        assert!(parse_obj("v nan 0 0\nvt 0 0\nf 1/1 1/1 1/1").is_err());
    }

    #[test]
    fn topology_mismatch_is_reported() {
        let a = parse_obj(QUAD).expect("valid").topology;
        let mut b = a.clone();
        assert!(a.check_same(&b).is_ok());
        b.tris[1] = [0, 3, 2];
        let e = a.check_same(&b).expect_err("differs");
        assert!(e.to_string().contains("face 2"), "{e}");
        let mut c = a.clone();
        c.vertex_count = 5;
        assert!(
            a.check_same(&c)
                .expect_err("count")
                .to_string()
                .contains("vertex count")
        );
    }

    #[test]
    fn write_then_parse_round_trips() {
        let m = parse_obj(QUAD).expect("valid");
        let mut buf = Vec::new();
        write_obj(&mut buf, "test", &m.positions, &m.topology).expect("write");
        let back = parse_obj(std::str::from_utf8(&buf).expect("utf8")).expect("parse");
        assert_eq!(back, m);
    }

    #[test]
    fn open_and_closed_components() {
        // A tetrahedron (closed) and a separate single triangle (open).
        let tris = [[0, 1, 2], [0, 3, 1], [1, 3, 2], [2, 3, 0], [4, 5, 6]];
        assert_eq!(
            open_triangles(&tris),
            vec![false, false, false, false, true]
        );
        // The quad is open: its outer edges are used once.
        let quad = parse_obj(QUAD).expect("valid");
        assert_eq!(open_triangles(&quad.topology.tris), vec![true, true]);
    }

    #[test]
    fn degenerate_triangles_give_zero_normals() {
        let p = [Vec3::ZERO, Vec3::ZERO, Vec3::X];
        let n = vertex_normals(&p, &[[0, 1, 2]]);
        assert!(n.iter().all(|n| *n == Vec3::ZERO));
    }
}
