//! Frame-to-frame linking: which feature of the next frame is which sphere of this one.
//!
//! Candidates of a feature are the next frame's features within `search_range`, found on a
//! grid of cells of that size. Features whose candidate sets overlap form subnetworks
//! (connected components of the candidate graph); in each, the assignment minimises the
//! total squared displacement, a feature left unlinked costing `search_range²` (as in
//! trackpy). A subnetwork of one feature and its one candidate links at once; larger ones
//! are solved exactly by the Hungarian algorithm (O(n³)) up to `max_subnet` features, past
//! which the links are made greedily, shortest first, and counted in
//! [`LinkStats::oversize_subnets`]. There is no memory: a sphere missed in one frame comes
//! back under a new id.

/// How features are linked. Lengths in pixels.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkParams {
    /// The largest displacement between two frames.
    pub search_range: f64,
    /// The largest subnetwork solved exactly (features of the earlier frame).
    pub max_subnet: usize,
}

impl Default for LinkParams {
    fn default() -> Self {
        LinkParams {
            search_range: 5.0,
            max_subnet: 200,
        }
    }
}

/// Why link parameters are refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid {param}: {message}")]
pub struct LinkError {
    pub param: &'static str,
    pub message: String,
}

/// What one step of linking did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    pub linked: usize,
    /// Subnetworks of more than one feature or candidate, solved as an assignment.
    pub subnets: usize,
    /// Of those, the ones over `max_subnet`, linked greedily.
    pub oversize_subnets: usize,
}

/// Links between two frames: `pairs[k] = (i, j)` says feature `i` of the earlier frame is
/// feature `j` of the later, `i` increasing.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Links {
    pub pairs: Vec<(usize, usize)>,
    pub stats: LinkStats,
}

/// Links the features of `a` to those of `b` (positions in pixels).
pub fn link_frames(a: &[[f64; 2]], b: &[[f64; 2]], params: &LinkParams) -> Links {
    let r = params.search_range;
    let r2 = r * r;
    let mut stats = LinkStats::default();
    if a.is_empty() || b.is_empty() {
        return Links {
            pairs: Vec::new(),
            stats,
        };
    }
    // Candidates of each feature of `a`, from a grid over `b`.
    let (mut x0, mut y0) = (f64::MAX, f64::MAX);
    let (mut x1, mut y1) = (f64::MIN, f64::MIN);
    for q in b {
        x0 = x0.min(q[0]);
        y0 = y0.min(q[1]);
        x1 = x1.max(q[0]);
        y1 = y1.max(q[1]);
    }
    let nx = (((x1 - x0) / r).floor() as usize + 1).max(1);
    let ny = (((y1 - y0) / r).floor() as usize + 1).max(1);
    let cell_of = |q: &[f64; 2]| -> (i64, i64) {
        (
            ((q[0] - x0) / r).floor() as i64,
            ((q[1] - y0) / r).floor() as i64,
        )
    };
    let mut start = vec![0u32; nx * ny + 1];
    for q in b {
        let (cx, cy) = cell_of(q);
        start[cy as usize * nx + cx as usize + 1] += 1;
    }
    for c in 0..nx * ny {
        start[c + 1] += start[c];
    }
    let mut fill = start.clone();
    let mut items = vec![0u32; b.len()];
    for (j, q) in b.iter().enumerate() {
        let (cx, cy) = cell_of(q);
        let c = cy as usize * nx + cx as usize;
        items[fill[c] as usize] = j as u32;
        fill[c] += 1;
    }
    let mut cand_start = Vec::with_capacity(a.len() + 1);
    let mut cand: Vec<(u32, f64)> = Vec::with_capacity(a.len() * 2);
    cand_start.push(0usize);
    for p in a {
        let (cx, cy) = cell_of(p);
        for gy in (cy - 1).max(0)..=(cy + 1).min(ny as i64 - 1) {
            for gx in (cx - 1).max(0)..=(cx + 1).min(nx as i64 - 1) {
                let c = gy as usize * nx + gx as usize;
                for &j in &items[start[c] as usize..start[c + 1] as usize] {
                    let q = b[j as usize];
                    let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2);
                    if d2 <= r2 {
                        cand.push((j, d2));
                    }
                }
            }
        }
        cand_start.push(cand.len());
    }
    let cands = |i: usize| &cand[cand_start[i]..cand_start[i + 1]];
    // How many features of `a` claim each feature of `b`.
    let mut claims = vec![0u32; b.len()];
    for &(j, _) in &cand {
        claims[j as usize] += 1;
    }
    let mut pairs = Vec::with_capacity(a.len());
    // Union-find over a (0..na) and b (na..na+nb) for the contested ones.
    let na = a.len();
    let mut uf = UnionFind::new(na + b.len());
    let mut contested = Vec::new();
    for i in 0..na {
        let c = cands(i);
        match c {
            [] => {}
            [(j, _)] if claims[*j as usize] == 1 => pairs.push((i, *j as usize)),
            _ => {
                contested.push(i);
                for &(j, _) in c {
                    uf.union(i, na + j as usize);
                }
            }
        }
    }
    // Group contested features by component.
    contested.sort_by_key(|&i| (uf.find(i), i));
    let mut k = 0;
    while k < contested.len() {
        let root = uf.find(contested[k]);
        let mut e = k;
        while e < contested.len() && uf.find(contested[e]) == root {
            e += 1;
        }
        let group = &contested[k..e];
        stats.subnets += 1;
        if group.len() > params.max_subnet {
            stats.oversize_subnets += 1;
            greedy(group, &cands, r2, &mut pairs);
        } else {
            assign(group, &cands, r2, &mut pairs);
        }
        k = e;
    }
    pairs.sort_unstable();
    stats.linked = pairs.len();
    Links { pairs, stats }
}

/// Exact minimum of the summed squared displacements over one subnetwork.
fn assign<'a>(
    group: &[usize],
    cands: &impl Fn(usize) -> &'a [(u32, f64)],
    r2: f64,
    pairs: &mut Vec<(usize, usize)>,
) {
    // Columns: the subnetwork's features of `b`, then one "unlinked" column per row.
    let mut cols: Vec<u32> = group
        .iter()
        .flat_map(|&i| cands(i).iter().map(|c| c.0))
        .collect();
    cols.sort_unstable();
    cols.dedup();
    let (n, nb) = (group.len(), cols.len());
    let big = 1e3 * r2 + 1.0;
    let size = n + nb;
    // Rows: the features of `a`, then dummies that absorb the unused columns at no cost.
    let mut cost = vec![0.0f64; size * size];
    for (ri, &i) in group.iter().enumerate() {
        let row = &mut cost[ri * size..(ri + 1) * size];
        row[..nb].fill(big);
        for &(j, d2) in cands(i) {
            let c = cols.binary_search(&j).expect("candidate is a column");
            row[c] = d2;
        }
        row[nb..].fill(big);
        row[nb + ri] = r2;
    }
    let assignment = hungarian(&cost, size);
    for (ri, &i) in group.iter().enumerate() {
        let c = assignment[ri];
        if c < nb && cost[ri * size + c] < big {
            pairs.push((i, cols[c] as usize));
        }
    }
}

/// Shortest links first, each feature used once: the fallback past `max_subnet`.
fn greedy<'a>(
    group: &[usize],
    cands: &impl Fn(usize) -> &'a [(u32, f64)],
    _r2: f64,
    pairs: &mut Vec<(usize, usize)>,
) {
    let mut all: Vec<(f64, usize, u32)> = group
        .iter()
        .flat_map(|&i| cands(i).iter().map(move |&(j, d2)| (d2, i, j)))
        .collect();
    all.sort_by(|p, q| p.0.total_cmp(&q.0).then(p.1.cmp(&q.1)).then(p.2.cmp(&q.2)));
    let mut used_a = std::collections::HashSet::new();
    let mut used_b = std::collections::HashSet::new();
    for (_, i, j) in all {
        if !used_a.contains(&i) && !used_b.contains(&j) {
            used_a.insert(i);
            used_b.insert(j);
            pairs.push((i, j as usize));
        }
    }
}

/// Minimum-cost perfect assignment of an `n x n` matrix (row-major): the column of each
/// row. The shortest-augmenting-path form with potentials, O(n³).
pub fn hungarian(cost: &[f64], n: usize) -> Vec<usize> {
    let inf = f64::INFINITY;
    // 1-based arrays as in the classic formulation; p[j] = row matched to column j.
    let mut u = vec![0.0; n + 1];
    let mut v = vec![0.0; n + 1];
    let mut p = vec![0usize; n + 1];
    let mut way = vec![0usize; n + 1];
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![inf; n + 1];
        let mut used = vec![false; n + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = inf;
            let mut j1 = 0;
            for j in 1..=n {
                if !used[j] {
                    let cur = cost[(i0 - 1) * n + (j - 1)] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut row_to_col = vec![0usize; n];
    for j in 1..=n {
        if p[j] > 0 {
            row_to_col[p[j] - 1] = j - 1;
        }
    }
    row_to_col
}

struct UnionFind {
    parent: Vec<u32>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        UnionFind {
            parent: (0..n as u32).collect(),
        }
    }

    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] as usize != x {
            let g = self.parent[self.parent[x] as usize];
            self.parent[x] = g;
            x = g as usize;
        }
        x
    }

    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            let (lo, hi) = if ra < rb { (ra, rb) } else { (rb, ra) };
            self.parent[hi] = lo as u32;
        }
    }
}

/// Links frame after frame and numbers trajectories.
#[derive(Debug, Clone)]
pub struct Linker {
    params: LinkParams,
    prev: Vec<[f64; 2]>,
    prev_ids: Vec<u64>,
    next_id: u64,
    frames: usize,
}

/// One frame's result: each feature's trajectory id, and the links from the previous frame.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Step {
    pub ids: Vec<u64>,
    pub links: Links,
}

impl Linker {
    pub fn new(params: LinkParams) -> Result<Self, LinkError> {
        let r = params.search_range;
        if !(r.is_finite() && r > 0.0) {
            return Err(LinkError {
                param: "search_range",
                message: format!("{r}: must be positive"),
            });
        }
        if params.max_subnet == 0 {
            return Err(LinkError {
                param: "max_subnet",
                message: "must be at least 1".into(),
            });
        }
        Ok(Linker {
            params,
            prev: Vec::new(),
            prev_ids: Vec::new(),
            next_id: 0,
            frames: 0,
        })
    }

    pub fn params(&self) -> &LinkParams {
        &self.params
    }

    /// The next frame's positions: ids carried over along links, new ids for the rest.
    pub fn link(&mut self, positions: &[[f64; 2]]) -> Step {
        let links = if self.frames == 0 {
            Links::default()
        } else {
            link_frames(&self.prev, positions, &self.params)
        };
        let mut ids = vec![u64::MAX; positions.len()];
        for &(i, j) in &links.pairs {
            ids[j] = self.prev_ids[i];
        }
        for id in ids.iter_mut().filter(|id| **id == u64::MAX) {
            *id = self.next_id;
            self.next_id += 1;
        }
        self.prev = positions.to_vec();
        self.prev_ids = ids.clone();
        self.frames += 1;
        Step { ids, links }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hungarian_finds_the_optimum_of_small_matrices() {
        // Brute force over permutations of 5.
        let n = 5;
        let cost: Vec<f64> = (0..n * n).map(|k| ((k * 37 + 11) % 17) as f64).collect();
        let a = hungarian(&cost, n);
        let total: f64 = (0..n).map(|i| cost[i * n + a[i]]).sum();
        let mut best = f64::MAX;
        let mut perm: Vec<usize> = (0..n).collect();
        fn rec(k: usize, perm: &mut Vec<usize>, cost: &[f64], n: usize, best: &mut f64) {
            if k == n {
                *best = best.min((0..n).map(|i| cost[i * n + perm[i]]).sum());
                return;
            }
            for s in k..n {
                perm.swap(k, s);
                rec(k + 1, perm, cost, n, best);
                perm.swap(k, s);
            }
        }
        rec(0, &mut perm, &cost, n, &mut best);
        assert_eq!(total, best);
    }

    #[test]
    fn a_contested_pair_takes_the_least_total_squared_displacement() {
        // Nearest first would link a0 -> b0 (0.9 px) and leave a1 -> b1 (3.1 px): 0.81 +
        // 9.61 px². Crossing, a0 -> b1 and a1 -> b0 (1.1 px each), costs 1.21 + 1.21.
        let a = [[0.0, 0.0], [2.0, 0.0]];
        let b = [[0.9, 0.0], [-1.1, 0.0]];
        let l = link_frames(&a, &b, &LinkParams::default());
        assert_eq!(l.pairs, vec![(0, 1), (1, 0)]);
        assert_eq!(l.stats.subnets, 1);
    }

    #[test]
    fn a_feature_out_of_range_starts_a_new_trajectory() {
        let mut lk = Linker::new(LinkParams {
            search_range: 2.0,
            ..LinkParams::default()
        })
        .unwrap();
        let s0 = lk.link(&[[0.0, 0.0], [10.0, 0.0]]);
        assert_eq!(s0.ids, vec![0, 1]);
        let s1 = lk.link(&[[10.5, 0.0], [0.5, 0.0], [30.0, 0.0]]);
        assert_eq!(s1.ids, vec![1, 0, 2]);
        let s2 = lk.link(&[[5.0, 5.0]]);
        assert_eq!(s2.ids, vec![3]);
        assert!(
            Linker::new(LinkParams {
                search_range: 0.0,
                ..LinkParams::default()
            })
            .is_err()
        );
    }
}
