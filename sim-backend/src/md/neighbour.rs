//! A Verlet list over a 2D cell grid, made for a layer one sphere thick.
//!
//! With the gap below 2 sigma the spheres' heights span less than one diameter, so binning in
//! z buys nothing: cells tile the periodic x-y square only, each at least (1 + skin) sigma wide,
//! and a half stencil (the cell itself and four forward neighbours) lists every pair once. A
//! pair is kept when its 3D distance is below (1 + skin) sigma, which the thin gap makes a
//! small fraction of the horizontal candidates. Each pair stores its periodic image shift, so
//! the force loop needs no minimum-image branch and the positions need wrapping only at a
//! rebuild. The list stays valid until some sphere has moved skin/2 (then no unlisted pair can
//! have come within sigma).

/// One sphere of a search, by value: held in registers while its candidates are tested (a
/// closure capturing them by reference reloaded them for every candidate, as the pushes to
/// the list might have changed them).
#[derive(Clone, Copy)]
struct Probe {
    i: u32,
    x: f64,
    y: f64,
    z: f64,
    cut2: f64,
}

impl Probe {
    /// Lists this sphere with each of the run `j` (positions `[x, y, z]`) within the radius,
    /// at the shift `[sx, sy]`, in order.
    #[inline(always)]
    fn visit(self, [x, y, z]: [&[f64]; 3], j: &[u32], [sx, sy]: [f64; 2], out: &mut Pairs) {
        let n = j.len();
        let (x, y, z) = (&x[..n], &y[..n], &z[..n]);
        for k in 0..n {
            let dx = (self.x - x[k]) + sx;
            let dy = (self.y - y[k]) + sy;
            let dz = self.z - z[k];
            if dx * dx + dy * dy + dz * dz < self.cut2 {
                out.i.push(self.i);
                out.j.push(j[k]);
                out.sx.push(sx);
                out.sy.push(sy);
            }
        }
    }
}

/// Listed pairs, in list order, with their periodic shifts.
#[derive(Debug, Clone, Default)]
pub(crate) struct Pairs {
    pub(crate) i: Vec<u32>,
    pub(crate) j: Vec<u32>,
    /// Added to x_i - x_j (resp. y) to get the separation of the nearest images.
    pub(crate) sx: Vec<f64>,
    pub(crate) sy: Vec<f64>,
}

impl Pairs {
    pub(crate) fn clear(&mut self) {
        self.i.clear();
        self.j.clear();
        self.sx.clear();
        self.sy.clear();
    }

    pub(crate) fn extend(&mut self, other: &Pairs) {
        self.i.extend_from_slice(&other.i);
        self.j.extend_from_slice(&other.j);
        self.sx.extend_from_slice(&other.sx);
        self.sy.extend_from_slice(&other.sy);
    }

    pub(crate) fn len(&self) -> usize {
        self.i.len()
    }
}

/// Pairs of spheres within the list radius, with their periodic shifts.
///
/// A build is three parts, so that threads can share the middle one: [`NeighbourList::bin`]
/// (spheres into cells), [`NeighbourList::search`] over any run of cell rows (the pairs of
/// rows in order, so runs searched apart and concatenated in row order are the list searched
/// whole), and [`NeighbourList::finish`].
#[derive(Debug, Clone, Default)]
pub(crate) struct NeighbourList {
    pub(crate) pairs: Pairs,
    /// Positions at the last rebuild.
    pub(crate) x0: Vec<f64>,
    pub(crate) y0: Vec<f64>,
    pub(crate) z0: Vec<f64>,
    cells: usize,
    cell_start: Vec<u32>,
    cell_of: Vec<u32>,
    sorted: Vec<u32>,
    /// Each sorted sphere's cell column and row.
    place: Vec<[u32; 2]>,
    /// Coordinates in `sorted` order, so that the search reads a cell's spheres contiguously.
    xs: Vec<f64>,
    ys: Vec<f64>,
    zs: Vec<f64>,
    fill: Vec<u32>,
    pub(crate) builds: u64,
}

impl NeighbourList {
    /// Cells per side for a box of side `l` and list radius `cutoff`; `None` if under three,
    /// where the half stencil would visit a cell twice.
    pub(crate) fn cells_for(l: f64, cutoff: f64) -> Option<usize> {
        let c = (l / cutoff).floor();
        (c >= 3.0).then_some(c as usize)
    }

    /// Rebuilds from positions already wrapped into [0, l).
    pub(crate) fn build(&mut self, x: &[f64], y: &[f64], z: &[f64], l: f64, cutoff: f64) {
        self.bin(x, y, z, l, cutoff);
        let mut pairs = std::mem::take(&mut self.pairs);
        pairs.clear();
        self.search(0..self.cells, l, cutoff, &mut pairs);
        self.pairs = pairs;
        self.x0.clear();
        self.x0.extend_from_slice(x);
        self.y0.clear();
        self.y0.extend_from_slice(y);
        self.z0.clear();
        self.z0.extend_from_slice(z);
        self.finish();
    }

    /// Cell rows of the grid, the unit [`NeighbourList::search`] splits on.
    pub(crate) fn rows(&self) -> usize {
        self.cells
    }

    /// Sorts the spheres into cells (stable in sphere index), from positions in [0, l).
    pub(crate) fn bin(&mut self, x: &[f64], y: &[f64], z: &[f64], l: f64, cutoff: f64) {
        let n = x.len();
        let cells = Self::cells_for(l, cutoff).expect("box checked at construction");
        self.cells = cells;
        let inv = cells as f64 / l;
        self.cell_start.clear();
        self.cell_start.resize(cells * cells + 1, 0);
        self.cell_of.clear();
        for i in 0..n {
            let cx = ((x[i] * inv) as usize).min(cells - 1);
            let cy = ((y[i] * inv) as usize).min(cells - 1);
            let c = cy * cells + cx;
            self.cell_of.push(c as u32);
            self.cell_start[c + 1] += 1;
        }
        for c in 0..cells * cells {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        self.sorted.clear();
        self.sorted.resize(n, 0);
        self.fill.clear();
        self.fill
            .extend_from_slice(&self.cell_start[..cells * cells]);
        self.place.clear();
        self.place.resize(n, [0, 0]);
        for i in 0..n {
            let c = self.cell_of[i] as usize;
            let at = self.fill[c] as usize;
            self.sorted[at] = i as u32;
            self.place[at] = [(c % cells) as u32, (c / cells) as u32];
            self.fill[c] += 1;
        }
        for (out, from) in [(&mut self.xs, x), (&mut self.ys, y), (&mut self.zs, z)] {
            out.clear();
            out.extend(self.sorted.iter().map(|&i| from[i as usize]));
        }
    }

    /// Appends to `out` the pairs whose first sphere lies in cell rows `rows`, in list order:
    /// cell by cell in row-major order, and in each cell sphere by sphere, the later spheres
    /// of its own cell, then those of the four forward cells (right, up-left, up, up-right).
    ///
    /// A stencil cell's periodic shift follows from whether it lies across a seam, once per
    /// cell and not per candidate: with cells at least the list radius wide and three or more
    /// a side, a pair within the radius has one nearest image, the one its cells name.
    pub(crate) fn search(
        &self,
        rows: std::ops::Range<usize>,
        l: f64,
        cutoff: f64,
        out: &mut Pairs,
    ) {
        let cells = self.cells;
        let cut2 = cutoff * cutoff;
        let n = self.sorted.len();
        let (xs, ys, zs, sorted) = (
            &self.xs[..n],
            &self.ys[..n],
            &self.zs[..n],
            &self.sorted[..n],
        );
        let starts = &self.cell_start[..cells * cells + 1];
        let place = &self.place[..n];
        let span = |c: usize| starts[c] as usize..starts[c + 1] as usize;
        // Sphere by sphere in cell order (the cells' row-major order), not cell by cell: most
        // cells are empty, and a branch on that per cell was mispredicted about once a sphere.
        let first = starts[(rows.start * cells).min(cells * cells)] as usize;
        let last = starts[(rows.end * cells).min(cells * cells)] as usize;
        for a in first..last {
            let [cx, cy] = place[a].map(|c| c as usize);
            let (up, sy_up) = if cy + 1 == cells {
                (0, -l)
            } else {
                (cy + 1, 0.0)
            };
            let (right, sx_right) = if cx + 1 == cells {
                (0, -l)
            } else {
                (cx + 1, 0.0)
            };
            let (left, sx_left) = if cx == 0 {
                (cells - 1, l)
            } else {
                (cx - 1, 0.0)
            };
            let me = Probe {
                i: sorted[a],
                x: xs[a],
                y: ys[a],
                z: zs[a],
                cut2,
            };
            // Off the seams a cell and its right neighbour, and the three cells above, are
            // each one run of the sorted spheres with one shift: two runs a sphere, five at a
            // seam, visited from one place so that the candidate loop is inlined once.
            let mut runs = [(0, 0, [0.0, 0.0]); 5];
            let mut count = 0;
            let mut add = |b: std::ops::Range<usize>, shift: [f64; 2]| {
                runs[count] = (b.start, b.end, shift);
                count += 1;
            };
            if cx + 1 != cells {
                add(a + 1..span(cy * cells + right).end, [0.0, 0.0]);
            } else {
                add(a + 1..span(cy * cells + cx).end, [0.0, 0.0]);
                add(span(cy * cells + right), [sx_right, 0.0]);
            }
            if cx != 0 && cx + 1 != cells {
                add(
                    span(up * cells + left).start..span(up * cells + right).end,
                    [0.0, sy_up],
                );
            } else {
                add(span(up * cells + left), [sx_left, sy_up]);
                add(span(up * cells + cx), [0.0, sy_up]);
                add(span(up * cells + right), [sx_right, sy_up]);
            }
            for &(from, to, shift) in &runs[..count] {
                let b = from..to;
                me.visit(
                    [&xs[b.clone()], &ys[b.clone()], &zs[b.clone()]],
                    &sorted[b],
                    shift,
                    out,
                );
            }
        }
    }

    /// Counts the build; `pairs` and the origin `x0`, `y0`, `z0` are in place.
    pub(crate) fn finish(&mut self) {
        self.builds += 1;
    }

    pub(crate) fn len(&self) -> usize {
        self.pairs.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Every pair within the radius is listed exactly once, across the periodic seams too.
    #[test]
    fn finds_all_pairs_once() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (l, cut, n) = (7.3, 1.15, 200);
        let x: Vec<f64> = (0..n).map(|_| rng.random::<f64>() * l).collect();
        let y: Vec<f64> = (0..n).map(|_| rng.random::<f64>() * l).collect();
        let z: Vec<f64> = (0..n).map(|_| 0.5 + rng.random::<f64>()).collect();
        let mut nl = NeighbourList::default();
        nl.build(&x, &y, &z, l, cut);
        let mut listed: Vec<(usize, usize)> = nl
            .pairs
            .i
            .iter()
            .zip(&nl.pairs.j)
            .map(|(&i, &j)| ((i as usize).min(j as usize), (i as usize).max(j as usize)))
            .collect();
        listed.sort();
        // Each pair's shift is the one to its nearest image.
        for p in 0..nl.len() {
            let (i, j) = (nl.pairs.i[p] as usize, nl.pairs.j[p] as usize);
            let (dx, dy) = (x[i] - x[j], y[i] - y[j]);
            assert_eq!(nl.pairs.sx[p], -l * (dx / l).round(), "pair {i} {j}");
            assert_eq!(nl.pairs.sy[p], -l * (dy / l).round(), "pair {i} {j}");
        }
        let mut brute = Vec::new();
        for i in 0..n {
            for j in i + 1..n {
                let mut dx = x[i] - x[j];
                let mut dy = y[i] - y[j];
                dx -= l * (dx / l).round();
                dy -= l * (dy / l).round();
                let dz = z[i] - z[j];
                if dx * dx + dy * dy + dz * dz < cut * cut {
                    brute.push((i, j));
                }
            }
        }
        assert_eq!(listed, brute);
        // Rows searched apart and concatenated in order are the list searched whole.
        let mut parts = Pairs::default();
        for rows in [0..1, 1..3, 3..nl.rows()] {
            let mut part = Pairs::default();
            nl.search(rows, l, cut, &mut part);
            parts.extend(&part);
        }
        assert_eq!(
            (&parts.i, &parts.j, &parts.sx, &parts.sy),
            (&nl.pairs.i, &nl.pairs.j, &nl.pairs.sx, &nl.pairs.sy)
        );
    }
}
