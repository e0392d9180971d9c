//! Which features lie near which: a grid of cells for distance queries, the greedy
//! suppression of features too close to a heavier one, and the neighbour lists (with the
//! colouring of their cells) the refinement sweeps over.
//!
//! A query tests the 3 x 3 cells around a point, eight candidates at a time and without
//! a branch per candidate: each cell holds its features' coordinates in whole lanes,
//! padded with points at infinity (an empty cell is one lane of them). With a few features
//! per cell, candidate loops of a few random iterations each would cost a mispredicted
//! branch per loop, more than the distances themselves.

use super::lanes::load;
use wide::f32x8;

const LANES: usize = 8;

/// The bounding box of points: `(x0, y0, x1, y1)`.
pub(super) fn bounds(pts: &[[f64; 2]]) -> (f64, f64, f64, f64) {
    pts.iter().fold(
        (f64::MAX, f64::MAX, f64::MIN, f64::MIN),
        |(x0, y0, x1, y1), q| (x0.min(q[0]), y0.min(q[1]), x1.max(q[0]), y1.max(q[1])),
    )
}

/// Points binned into square cells over their bounding box.
pub(super) struct Cells {
    x0: f64,
    y0: f64,
    size: f64,
    nx: usize,
    ny: usize,
    /// Cell `c`'s lanes are `lanes[c]..lanes[c + 1]` (in units of [`LANES`] slots).
    lanes: Vec<u32>,
    /// Coordinates relative to `(x0, y0)` (f32 keeps 1e-4 px over 1000 px) and indices;
    /// padding slots lie at infinity.
    xs: Vec<f32>,
    ys: Vec<f32>,
    ids: Vec<u32>,
    /// The points of cell `c`, in increasing order: `members[start[c]..start[c + 1]]`.
    start: Vec<u32>,
    members: Vec<u32>,
}

impl Cells {
    /// Cells `size` wide (a query's radius must not exceed it).
    pub fn new(pts: &[[f64; 2]], size: f64) -> Self {
        let (x0, y0, x1, y1) = bounds(pts);
        let nx = (((x1 - x0) / size).floor() as usize + 1).max(1);
        let ny = (((y1 - y0) / size).floor() as usize + 1).max(1);
        let mut cells = Cells {
            x0,
            y0,
            size,
            nx,
            ny,
            lanes: Vec::new(),
            xs: Vec::new(),
            ys: Vec::new(),
            ids: Vec::new(),
            start: vec![0; nx * ny + 1],
            members: vec![0; pts.len()],
        };
        let cell_of: Vec<u32> = pts
            .iter()
            .map(|q| {
                let (cx, cy) = cells.cell(q[0], q[1]);
                (cy * nx + cx) as u32
            })
            .collect();
        for &c in &cell_of {
            cells.start[c as usize + 1] += 1;
        }
        for c in 0..nx * ny {
            cells.start[c + 1] += cells.start[c];
        }
        let mut fill = cells.start.clone();
        for (i, &c) in cell_of.iter().enumerate() {
            cells.members[fill[c as usize] as usize] = i as u32;
            fill[c as usize] += 1;
        }
        // Every cell at least one lane, so a query's loop over a cell nearly always runs
        // once.
        cells.lanes = Vec::with_capacity(nx * ny + 1);
        cells.lanes.push(0);
        for c in 0..nx * ny {
            let count = (cells.start[c + 1] - cells.start[c]) as usize;
            let used = count.div_ceil(LANES).max(1) as u32;
            cells.lanes.push(cells.lanes[c] + used);
        }
        let slots = cells.lanes[nx * ny] as usize * LANES;
        cells.xs = vec![f32::INFINITY; slots];
        cells.ys = vec![f32::INFINITY; slots];
        cells.ids = vec![u32::MAX; slots];
        for c in 0..nx * ny {
            let base = cells.lanes[c] as usize * LANES;
            let run = cells.start[c] as usize..cells.start[c + 1] as usize;
            for (k, &i) in cells.members[run].iter().enumerate() {
                let q = pts[i as usize];
                cells.xs[base + k] = (q[0] - x0) as f32;
                cells.ys[base + k] = (q[1] - y0) as f32;
                cells.ids[base + k] = i;
            }
        }
        cells
    }

    /// Keeps the points whose `renumber` is not `u32::MAX`, under that number (increasing
    /// with the old one, so each cell's members stay in order); the others' slots become
    /// padding.
    fn retain(&mut self, renumber: &[u32]) {
        let runs = (0..self.nx * self.ny)
            .map(|c| &self.members[self.start[c] as usize..self.start[c + 1] as usize]);
        (self.start, self.members) = renumbered(runs, renumber);
        for (k, id) in self.ids.iter_mut().enumerate() {
            if *id != u32::MAX {
                *id = renumber[*id as usize];
                if *id == u32::MAX {
                    self.xs[k] = f32::INFINITY;
                    self.ys[k] = f32::INFINITY;
                }
            }
        }
    }

    fn cell(&self, x: f64, y: f64) -> (usize, usize) {
        (
            (((x - self.x0) / self.size).max(0.0) as usize).min(self.nx - 1),
            (((y - self.y0) / self.size).max(0.0) as usize).min(self.ny - 1),
        )
    }

    /// Calls `f` with every point closer than `sqrt(r2)` to `(x, y)` (itself included),
    /// in the order of the cells, then of the points in a cell. `sqrt(r2)` at most the
    /// cell size.
    #[inline]
    pub fn within(&self, x: f64, y: f64, r2: f32, mut f: impl FnMut(u32)) {
        let (gx, gy) = self.cell(x, y);
        let (xa, xb) = (gx.saturating_sub(1), (gx + 1).min(self.nx - 1));
        for cy in gy.saturating_sub(1)..=(gy + 1).min(self.ny - 1) {
            let row = cy * self.nx;
            let lanes = self.lanes[row + xa] as usize..self.lanes[row + xb + 1] as usize;
            self.hits_in(lanes, x, y, r2, None, &mut f);
        }
    }

    /// Calls `f` with the points closer than `sqrt(r2)` to `(x, y)` in lanes `lanes`,
    /// with an index above `after` only, if given.
    #[inline]
    fn hits_in(
        &self,
        lanes: std::ops::Range<usize>,
        x: f64,
        y: f64,
        r2: f32,
        after: Option<u32>,
        mut f: impl FnMut(u32),
    ) {
        let (px, py) = (
            f32x8::splat((x - self.x0) as f32),
            f32x8::splat((y - self.y0) as f32),
        );
        let lim = f32x8::splat(r2);
        for l in lanes {
            let k = l * LANES;
            let dx = load(&self.xs, k) - px;
            let dy = load(&self.ys, k) - py;
            let mut hits = dx.mul_add(dx, dy * dy).simd_lt(lim).to_bitmask();
            while hits != 0 {
                let j = self.ids[k + hits.trailing_zeros() as usize];
                if after.is_none_or(|a| j > a) {
                    f(j);
                }
                hits &= hits - 1;
            }
        }
    }

    /// Half of [`Self::within`] for point `i` at `(x, y)`: the points of its own cell after
    /// it, and those of the cell to its right and of the three below, so that each pair of
    /// points closer than `sqrt(r2)` is met once, from one of its two points.
    pub fn forward(&self, i: u32, x: f64, y: f64, r2: f32, mut f: impl FnMut(u32)) {
        let (gx, gy) = self.cell(x, y);
        let row = gy * self.nx;
        let own = self.lanes[row + gx] as usize..self.lanes[row + gx + 1] as usize;
        self.hits_in(own, x, y, r2, Some(i), &mut f);
        if gx + 1 < self.nx {
            let right = self.lanes[row + gx + 1] as usize..self.lanes[row + gx + 2] as usize;
            self.hits_in(right, x, y, r2, None, &mut f);
        }
        if gy + 1 < self.ny {
            let row = row + self.nx;
            let (xa, xb) = (gx.saturating_sub(1), (gx + 1).min(self.nx - 1));
            let below = self.lanes[row + xa] as usize..self.lanes[row + xb + 1] as usize;
            self.hits_in(below, x, y, r2, None, &mut f);
        }
    }
}

/// CSR lists (`start`, `items`) of the given runs of indices, each index replaced by its
/// `renumber` and dropped where that is `u32::MAX`.
fn renumbered<'a>(runs: impl Iterator<Item = &'a [u32]>, renumber: &[u32]) -> (Vec<u32>, Vec<u32>) {
    let mut start = vec![0];
    let mut items = Vec::new();
    for run in runs {
        items.extend(
            run.iter()
                .map(|&i| renumber[i as usize])
                .filter(|&m| m != u32::MAX),
        );
        start.push(items.len() as u32);
    }
    (start, items)
}

/// Indices kept when, in decreasing `weight` order, an item is dropped if a kept one lies
/// closer than `radius`; kept indices come back in increasing order.
///
/// An item with no other within `radius` is kept whatever the order and drops no one, so
/// only the others (a few in a frame of separated spheres) are sorted and tested in turn.
pub(super) fn suppress(pts: &[[f64; 2]], weight: impl Fn(usize) -> f64, radius: f64) -> Vec<usize> {
    let n = pts.len();
    if radius <= 0.0 || n == 0 {
        return (0..n).collect();
    }
    let (x0, y0, x1, y1) = bounds(pts);
    // About one item per cell, so the grid costs no more than the items.
    let cells = Cells::new(pts, radius.max(((x1 - x0) * (y1 - y0) / n as f64).sqrt()));
    let r2 = (radius * radius) as f32;
    let crowded: Vec<bool> = (0..n)
        .map(|i| {
            let mut near = false;
            cells.within(pts[i][0], pts[i][1], r2, |j| near |= j as usize != i);
            near
        })
        .collect();
    greedy(n, &crowded, weight, |i, f| {
        cells.within(pts[i][0], pts[i][1], r2, |j| {
            if j as usize != i {
                f(j as usize)
            }
        })
    })
}

/// [`suppress`] for distinct pixels in row-major order (`px[i] = (x, y)`, sorted by `y`,
/// then `x`), as the band-pass gives its candidates: the pixels are marked in a bitmap, and
/// a pixel's others within `radius` are the marked bits of a few words about it, masked by
/// the disc, with no grid to build and no branch per pair: on a lab frame's candidates,
/// nearly all alone, building the grid of [`suppress`] costs more than the test itself.
pub(super) fn suppress_pixels(
    px: &[(u32, u32)],
    weight: impl Fn(usize) -> f64,
    radius: f64,
) -> Vec<usize> {
    let n = px.len();
    debug_assert!(px.is_sorted_by_key(|&(x, y)| (y, x)));
    // Within radius: |dx| and |dy| at most `reach`, and dx² + dy² < radius².
    let reach = (radius.ceil() as i64 - 1).max(0) as usize;
    if radius <= 0.0 || n == 0 || 2 * reach + 1 > 64 {
        let pts: Vec<[f64; 2]> = px.iter().map(|&(x, y)| [x.into(), y.into()]).collect();
        return suppress(&pts, weight, radius);
    }
    let r2 = radius * radius;
    // The disc's bits, row by row: bit `dx + reach` of `masks[dy + reach]`.
    let masks: Vec<u64> = (0..=2 * reach)
        .map(|a| {
            let dy = a as f64 - reach as f64;
            (0..=2 * reach)
                .filter(|&b| {
                    let dx = b as f64 - reach as f64;
                    dx * dx + dy * dy < r2
                })
                .fold(0u64, |m, b| m | 1 << b)
        })
        .collect();
    // Pixel (x, y) at bit x + reach of row y + reach: the window of a pixel's
    // neighbourhood then starts at bit x, never before the row.
    let width = px.iter().map(|p| p.0).max().unwrap_or(0) as usize + 1 + 2 * reach;
    let words = width.div_ceil(64) + 1;
    let rows = px[n - 1].1 as usize + 1 + 2 * reach;
    let mut bits = vec![0u64; words * rows];
    for &(x, y) in px {
        let c = x as usize + reach;
        bits[(y as usize + reach) * words + c / 64] |= 1 << (c % 64);
    }
    // The bits of row `r` from bit `x` on.
    let window = |r: usize, x: usize| {
        let (k, sh) = (r * words + x / 64, x % 64);
        let hi = if sh == 0 { 0 } else { bits[k + 1] << (64 - sh) };
        (bits[k] >> sh) | hi
    };
    let others = |i: usize, dy: usize| {
        let (x, y) = (px[i].0 as usize, px[i].1 as usize);
        let own = if dy == reach { !(1u64 << reach) } else { !0 };
        window(y + dy, x) & masks[dy] & own
    };
    let crowded: Vec<bool> = (0..n)
        .map(|i| (0..=2 * reach).any(|dy| others(i, dy) != 0))
        .collect();
    // The crowded ones' others (a few per frame), found back by their coordinates.
    greedy(n, &crowded, weight, |i, f| {
        let (x, y) = (px[i].0 as usize, px[i].1 as usize);
        for dy in 0..=2 * reach {
            let mut m = others(i, dy);
            while m != 0 {
                let b = m.trailing_zeros() as usize;
                m &= m - 1;
                let q = ((x + b - reach) as u32, (y + dy - reach) as u32);
                let j = px
                    .binary_search_by_key(&(q.1, q.0), |&(x, y)| (y, x))
                    .expect("a marked pixel is a candidate");
                f(j);
            }
        }
    })
}

/// The greedy pass of [`suppress`], given which items have another within the radius
/// and a way to visit those others (`near(i, f)` calls `f` on each).
fn greedy(
    n: usize,
    crowded: &[bool],
    weight: impl Fn(usize) -> f64,
    near: impl Fn(usize, &mut dyn FnMut(usize)),
) -> Vec<usize> {
    let mut order: Vec<(f64, u32)> = (0..n)
        .filter(|&i| crowded[i])
        .map(|i| (weight(i), i as u32))
        .collect();
    order.sort_unstable_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
    // 0: isolated (kept), 1: crowded and kept, 2: crowded, not (yet) kept.
    let mut state: Vec<u8> = crowded.iter().map(|&c| 2 * u8::from(c)).collect();
    for &(_, i) in &order {
        let mut blocked = false;
        near(i as usize, &mut |j| blocked |= state[j] == 1);
        if !blocked {
            state[i as usize] = 1;
        }
    }
    (0..n).filter(|&i| state[i] < 2).collect()
}

/// For each feature, the others within `reach` (CSR lists, in the order their pairs are
/// met by [`Cells::forward`]); and the features by cells `reach` wide, the cells in four colours
/// by the parity of their column and row. Two features in different cells of one colour
/// lie at least a cell apart along one axis, so are never neighbours.
pub(super) struct Neighbours {
    start: Vec<u32>,
    items: Vec<u32>,
    cells: Cells,
    /// The non-empty cells of each colour.
    pub colours: [Vec<u32>; 4],
}

impl Neighbours {
    pub fn new(pos: &[[f64; 2]], reach: f64) -> Self {
        let cells = Cells::new(pos, reach);
        let r2 = (reach * reach) as f32;
        // Each pair once (half the distance tests of a query per point), then both ways.
        let mut pairs: Vec<(u32, u32)> = Vec::with_capacity(pos.len() * 4);
        for (i, &[x, y]) in pos.iter().enumerate() {
            cells.forward(i as u32, x, y, r2, |j| pairs.push((i as u32, j)));
        }
        let mut start = vec![0u32; pos.len() + 1];
        for &(i, j) in &pairs {
            start[i as usize + 1] += 1;
            start[j as usize + 1] += 1;
        }
        for k in 0..pos.len() {
            start[k + 1] += start[k];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; 2 * pairs.len()];
        for &(i, j) in &pairs {
            items[fill[i as usize] as usize] = j;
            fill[i as usize] += 1;
            items[fill[j as usize] as usize] = i;
            fill[j as usize] += 1;
        }
        let mut colours: [Vec<u32>; 4] = Default::default();
        for cy in 0..cells.ny {
            for cx in 0..cells.nx {
                let c = cy * cells.nx + cx;
                if cells.start[c + 1] > cells.start[c] {
                    colours[(cx & 1) | ((cy & 1) << 1)].push(c as u32);
                }
            }
        }
        Neighbours {
            start,
            items,
            cells,
            colours,
        }
    }

    /// The lists of the features `keep` only (increasing indices into the positions the
    /// lists were built on), numbered `0..keep.len()` in that order: what building them
    /// again on those features' positions gives, up to the order within a list and the
    /// cells' placement, at a tenth of the cost (the separation test drops a feature or
    /// two in most lab frames).
    pub fn retain(&mut self, keep: &[usize]) {
        let mut renumber = vec![u32::MAX; self.start.len() - 1];
        for (k, &i) in keep.iter().enumerate() {
            renumber[i] = k as u32;
        }
        (self.start, self.items) = renumbered(keep.iter().map(|&i| self.of(i)), &renumber);
        self.cells.retain(&renumber);
        let cells = &self.cells;
        for colour in &mut self.colours {
            colour.retain(|&c| cells.start[c as usize + 1] > cells.start[c as usize]);
        }
    }

    pub fn of(&self, i: usize) -> &[u32] {
        &self.items[self.start[i] as usize..self.start[i + 1] as usize]
    }

    /// The features of cell `c`, in increasing order.
    pub fn members(&self, c: usize) -> &[u32] {
        let s = &self.cells.start;
        &self.cells.members[s[c] as usize..s[c + 1] as usize]
    }

    /// The least distance between two neighbours, px (infinite with none).
    pub fn closest(&self, pos: &[[f64; 2]]) -> f32 {
        (0..pos.len())
            .flat_map(|i| self.of(i).iter().map(move |&j| (i, j as usize)))
            .map(|(i, j)| (pos[i][0] - pos[j][0]).powi(2) + (pos[i][1] - pos[j][1]).powi(2))
            .fold(f64::INFINITY, f64::min)
            .sqrt() as f32
    }

    /// [`suppress`] from the lists, for a `radius` within their reach: the features kept.
    pub fn suppress(
        &self,
        pos: &[[f64; 2]],
        weight: impl Fn(usize) -> f64,
        radius: f64,
    ) -> Vec<usize> {
        let n = pos.len();
        let r2 = radius * radius;
        let close = |i: usize, j: u32| {
            let q = pos[j as usize];
            (q[0] - pos[i][0]).powi(2) + (q[1] - pos[i][1]).powi(2) < r2
        };
        let crowded: Vec<bool> = (0..n)
            .map(|i| self.of(i).iter().any(|&j| close(i, j)))
            .collect();
        greedy(n, &crowded, weight, |i, f| {
            for &j in self.of(i) {
                if close(i, j) {
                    f(j as usize)
                }
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn uniform(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed;
        move || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Clusters of one to four points around random centres.
    fn clustered(n: usize, side: f64, seed: u64) -> Vec<[f64; 2]> {
        let mut u = uniform(seed);
        let mut pts = Vec::new();
        while pts.len() < n {
            let (cx, cy) = (u() * side, u() * side);
            for _ in 0..1 + (u() * 4.0) as usize {
                pts.push([cx + 4.0 * (u() - 0.5), cy + 4.0 * (u() - 0.5)]);
            }
        }
        pts
    }

    /// The greedy suppression, directly: every pair tested, in decreasing weight order.
    fn suppress_directly(pts: &[[f64; 2]], w: &[f64], radius: f64) -> Vec<usize> {
        let mut order: Vec<usize> = (0..pts.len()).collect();
        order.sort_by(|&a, &b| w[b].total_cmp(&w[a]).then(a.cmp(&b)));
        let mut kept: Vec<usize> = Vec::new();
        for i in order {
            let [x, y] = pts[i];
            if kept
                .iter()
                .all(|&k| (pts[k][0] - x).hypot(pts[k][1] - y) >= radius)
            {
                kept.push(i);
            }
        }
        kept.sort_unstable();
        kept
    }

    /// Clustered points, and the same rounded to distinct pixels in row-major order, at
    /// radii below, at and above whole pixels: each suppression keeps what the direct
    /// greedy keeps.
    #[test]
    fn suppression_keeps_what_the_direct_greedy_keeps() {
        let mut u = uniform(7);
        for (n, side, radius, seed) in [
            (400, 200.0, 3.0, 1),
            (300, 60.0, 5.5, 2),
            (50, 500.0, 2.0, 3),
            (400, 120.0, 2.75, 4),
            (200, 300.0, 1.5, 6),
        ] {
            let pts = clustered(n, side, seed);
            let mut px: Vec<(u32, u32)> = pts
                .iter()
                .map(|q| (q[0].round().max(0.0) as u32, q[1].round().max(0.0) as u32))
                .collect();
            px.sort_unstable_by_key(|&(x, y)| (y, x));
            px.dedup();
            let on_pixels: Vec<[f64; 2]> = px.iter().map(|&(x, y)| [x.into(), y.into()]).collect();
            for (pts, pixels) in [(&pts, None), (&on_pixels, Some(&px))] {
                // Ties in weight too.
                let w: Vec<f64> = (0..pts.len()).map(|_| (u() * 20.0).floor()).collect();
                let want = suppress_directly(pts, &w, radius);
                assert!(
                    want.len() < pts.len() && !want.is_empty(),
                    "radius {radius}"
                );
                assert_eq!(suppress(pts, |i| w[i], radius), want, "n {n} side {side}");
                let nb = Neighbours::new(pts, radius + 1.0);
                assert_eq!(nb.suppress(pts, |i| w[i], radius), want, "lists, n {n}");
                if let Some(px) = pixels {
                    let got = suppress_pixels(px, |i| w[i], radius);
                    assert_eq!(got, want, "pixels, radius {radius}");
                }
            }
        }
    }

    /// The lists of `nb` against every pair of `pts`, and its cells and colours: each
    /// feature in exactly one cell, cells' members in order, no two of one colour's cells
    /// sharing neighbours.
    fn check_lists(pts: &[[f64; 2]], nb: &Neighbours, reach: f64) {
        for (i, p) in pts.iter().enumerate() {
            let mut got: Vec<u32> = nb.of(i).to_vec();
            got.sort_unstable();
            let want: Vec<u32> = (0..pts.len() as u32)
                .filter(|&j| {
                    let q = pts[j as usize];
                    j as usize != i && (q[0] - p[0]).hypot(q[1] - p[1]) < reach
                })
                .collect();
            assert_eq!(got, want, "feature {i}");
        }
        let mut seen = vec![0; pts.len()];
        for cells in &nb.colours {
            let mut colour_of = vec![usize::MAX; pts.len()];
            for (k, &c) in cells.iter().enumerate() {
                let m = nb.members(c as usize);
                assert!(!m.is_empty() && m.is_sorted(), "cell {c}: {m:?}");
                for &i in m {
                    seen[i as usize] += 1;
                    colour_of[i as usize] = k;
                }
            }
            for i in 0..pts.len() {
                if colour_of[i] == usize::MAX {
                    continue;
                }
                for &j in nb.of(i) {
                    let cj = colour_of[j as usize];
                    assert!(cj == usize::MAX || cj == colour_of[i], "{i} and {j}");
                }
            }
        }
        assert!(seen.iter().all(|&s| s == 1));
    }

    #[test]
    fn neighbour_lists_hold_every_pair_within_reach_and_no_other() {
        // Dense enough that some cells hold more than one lane of points.
        let pts = clustered(2000, 150.0, 5);
        let reach = 6.0;
        let nb = Neighbours::new(&pts, reach);
        let c = &nb.cells;
        assert!((0..c.nx * c.ny).any(|k| c.start[k + 1] - c.start[k] > LANES as u32));
        check_lists(&pts, &nb, reach);
    }

    /// Dropping features, the extreme ones (which set the grid's origin) and whole cells
    /// among them, leaves the lists of the others, as if built on them alone.
    #[test]
    fn retained_lists_are_those_of_the_features_kept() {
        let pts = clustered(2000, 150.0, 6);
        let reach = 6.0;
        let mut nb = Neighbours::new(&pts, reach);
        let (x0, _, x1, _) = bounds(&pts);
        let mut u = uniform(7);
        let keep: Vec<usize> = (0..pts.len())
            .filter(|&i| pts[i][0] != x0 && pts[i][0] != x1 && u() > 0.3)
            .collect();
        nb.retain(&keep);
        let kept: Vec<[f64; 2]> = keep.iter().map(|&i| pts[i]).collect();
        check_lists(&kept, &nb, reach);
        // And the lists still answer queries of the kept features only.
        let mut found = Vec::new();
        nb.cells
            .within(kept[0][0], kept[0][1], 1e6, |j| found.push(j));
        assert!(found.iter().all(|&j| (j as usize) < kept.len()));
    }
}
