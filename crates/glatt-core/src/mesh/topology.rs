//! Connectivity of a triangle mesh: vertex 1-rings in CSR form (the pattern shared by `L`, the
//! rows of the FEM Hessian and the assembly of every energy), edge-face counts, boundary and
//! connected components. Everything here is O(n + m) up to the sort of each (short) 1-ring.

/// Connectivity in system numbering.
#[derive(Debug, Clone)]
pub(crate) struct Topology {
    /// Row pointer of the 1-ring adjacency (each row: the vertex and its neighbours, sorted).
    pub adj_ptr: Vec<usize>,
    /// Columns of the 1-ring adjacency.
    pub adj_cols: Vec<usize>,
    /// For every slot `s` (row `v`, column `w`), the slot of `(w, v)`.
    pub transpose_slot: Vec<usize>,
    /// For every face and corner pair `(a, b)`, the slot of `(f[a], f[b])`, at index `3 a + b`.
    pub face_slots: Vec<[usize; 9]>,
    /// Per slot `(v, w)` with `v < w`: the number of faces on edge `vw` (0 elsewhere).
    pub edge_faces: Vec<u32>,
    /// Per vertex: on an edge with exactly one face.
    pub boundary: Vec<bool>,
    /// Per vertex: connected component label.
    pub component: Vec<usize>,
    /// Number of connected components.
    pub num_components: usize,
}

/// Path-halving union-find root.
fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}

fn union(parent: &mut [usize], a: usize, b: usize) {
    let (ra, rb) = (find(parent, a), find(parent, b));
    if ra != rb {
        let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
        parent[hi] = lo;
    }
}

impl Topology {
    /// Builds the connectivity of `n` vertices and `faces` (indices already checked `< n`, no
    /// repeated index within a face).
    pub fn build(n: usize, faces: &[[usize; 3]]) -> Self {
        // 1-ring rows with duplicates: every corner contributes the three face vertices.
        let mut ptr = vec![0usize; n + 1];
        for f in faces {
            for &v in f {
                ptr[v + 1] += 3;
            }
        }
        for i in 0..n {
            ptr[i + 1] += ptr[i];
        }
        let mut fill = ptr.clone();
        let mut raw = vec![0usize; ptr[n]];
        for f in faces {
            for &v in f {
                let k = fill[v];
                raw[k..k + 3].copy_from_slice(f);
                fill[v] += 3;
            }
        }
        let mut adj_ptr = Vec::with_capacity(n + 1);
        adj_ptr.push(0);
        let mut adj_cols = Vec::with_capacity(raw.len() / 2 + n);
        for v in 0..n {
            let row = &mut raw[ptr[v]..ptr[v + 1]];
            row.sort_unstable();
            let start = adj_cols.len();
            for &c in row.iter() {
                if adj_cols.len() == start || adj_cols.last() != Some(&c) {
                    adj_cols.push(c);
                }
            }
            if adj_cols.len() == start {
                // An isolated vertex keeps its diagonal slot so every row is non-empty.
                adj_cols.push(v);
            }
            adj_ptr.push(adj_cols.len());
        }
        let slot = |v: usize, w: usize| -> usize {
            let row = &adj_cols[adj_ptr[v]..adj_ptr[v + 1]];
            adj_ptr[v] + row.binary_search(&w).unwrap_or(0)
        };
        let face_slots: Vec<[usize; 9]> = faces
            .iter()
            .map(|f| {
                let mut s = [0usize; 9];
                for a in 0..3 {
                    for b in 0..3 {
                        s[3 * a + b] = slot(f[a], f[b]);
                    }
                }
                s
            })
            .collect();
        let mut transpose_slot = vec![0usize; adj_cols.len()];
        for v in 0..n {
            for s in adj_ptr[v]..adj_ptr[v + 1] {
                transpose_slot[s] = slot(adj_cols[s], v);
            }
        }
        let mut edge_faces = vec![0u32; adj_cols.len()];
        for (f, s) in faces.iter().zip(&face_slots) {
            for (a, b) in [(1usize, 2usize), (2, 0), (0, 1)] {
                let k = if f[a] < f[b] { s[3 * a + b] } else { s[3 * b + a] };
                edge_faces[k] = edge_faces[k].saturating_add(1);
            }
        }
        let mut boundary = vec![false; n];
        for v in 0..n {
            for s in adj_ptr[v]..adj_ptr[v + 1] {
                if edge_faces[s] == 1 {
                    boundary[v] = true;
                    boundary[adj_cols[s]] = true;
                }
            }
        }
        let mut parent: Vec<usize> = (0..n).collect();
        for f in faces {
            union(&mut parent, f[0], f[1]);
            union(&mut parent, f[0], f[2]);
        }
        let mut label = vec![usize::MAX; n];
        let mut component = vec![0usize; n];
        let mut num_components = 0;
        for (v, comp) in component.iter_mut().enumerate() {
            let r = find(&mut parent, v);
            if label[r] == usize::MAX {
                label[r] = num_components;
                num_components += 1;
            }
            *comp = label[r];
        }
        Self {
            adj_ptr,
            adj_cols,
            transpose_slot,
            face_slots,
            edge_faces,
            boundary,
            component,
            num_components,
        }
    }

    /// The first edge with more than two faces, as `(a, b, count)`.
    pub fn first_nonmanifold_edge(&self) -> Option<(usize, usize, u32)> {
        for v in 0..self.adj_ptr.len() - 1 {
            for s in self.adj_ptr[v]..self.adj_ptr[v + 1] {
                if self.edge_faces[s] > 2 {
                    return Some((v, self.adj_cols[s], self.edge_faces[s]));
                }
            }
        }
        None
    }

    /// The vertices (ascending) where separate fans of faces meet without a shared edge (a
    /// "bowtie"). The link of a vertex (the opposite edge of each of its faces) is one path or
    /// one cycle on a manifold: the slots `(v, a)`, `(v, b)` of a face's two other corners are
    /// joined, and a vertex whose neighbour slots fall into several sets is pinched.
    pub fn pinched_vertices(&self) -> Vec<usize> {
        let mut parent: Vec<usize> = (0..self.adj_cols.len()).collect();
        for slots in &self.face_slots {
            for k in 0..3 {
                union(&mut parent, slots[3 * k + (k + 1) % 3], slots[3 * k + (k + 2) % 3]);
            }
        }
        let mut roots = Vec::new();
        (0..self.adj_ptr.len() - 1)
            .filter(|&v| {
                roots.clear();
                roots.extend(
                    (self.adj_ptr[v]..self.adj_ptr[v + 1])
                        .filter(|&s| self.adj_cols[s] != v)
                        .map(|s| find(&mut parent, s)),
                );
                roots.sort_unstable();
                roots.dedup();
                roots.len() > 1
            })
            .collect()
    }

    /// Boundary edges `[a, b]`, `a < b`, in row order.
    pub fn boundary_edges(&self) -> Vec<[usize; 2]> {
        let mut out = Vec::new();
        for v in 0..self.adj_ptr.len() - 1 {
            for s in self.adj_ptr[v]..self.adj_ptr[v + 1] {
                if self.edge_faces[s] == 1 {
                    out.push([v, self.adj_cols[s]]);
                }
            }
        }
        out
    }

    /// Boundary vertices grouped by connectivity along boundary edges.
    pub fn boundary_components(&self) -> Vec<Vec<usize>> {
        let n = self.boundary.len();
        let mut parent: Vec<usize> = (0..n).collect();
        for [a, b] in self.boundary_edges() {
            union(&mut parent, a, b);
        }
        let mut label = vec![usize::MAX; n];
        let mut groups: Vec<Vec<usize>> = Vec::new();
        for v in 0..n {
            if !self.boundary[v] {
                continue;
            }
            let r = find(&mut parent, v);
            if label[r] == usize::MAX {
                label[r] = groups.len();
                groups.push(Vec::new());
            }
            groups[label[r]].push(v);
        }
        groups
    }
}
