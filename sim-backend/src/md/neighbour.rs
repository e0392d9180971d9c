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

/// Pairs of spheres within the list radius, with their periodic shifts.
#[derive(Debug, Clone, Default)]
pub(crate) struct NeighbourList {
    pub(crate) pair_i: Vec<u32>,
    pub(crate) pair_j: Vec<u32>,
    /// Added to x_i - x_j (resp. y) to get the separation of the nearest images.
    pub(crate) shift_x: Vec<f64>,
    pub(crate) shift_y: Vec<f64>,
    /// Positions at the last rebuild.
    pub(crate) x0: Vec<f64>,
    pub(crate) y0: Vec<f64>,
    pub(crate) z0: Vec<f64>,
    /// For each sphere, the pairs it belongs to in increasing pair order (CSR), with +1 where it
    /// is `i` and -1 where it is `j`: lets threads gather pair forces in exactly the order the
    /// serial loop scatters them. Built only when a pool is in use.
    pub(crate) incident_start: Vec<u32>,
    pub(crate) incident: Vec<(u32, f64)>,
    cells: usize,
    cell_start: Vec<u32>,
    cell_of: Vec<u32>,
    sorted: Vec<u32>,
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
    pub(crate) fn build(
        &mut self,
        x: &[f64],
        y: &[f64],
        z: &[f64],
        l: f64,
        cutoff: f64,
        incidence: bool,
    ) {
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
        // Counting sort, stable in particle index.
        self.fill.clear();
        self.fill
            .extend_from_slice(&self.cell_start[..cells * cells]);
        for i in 0..n {
            let c = self.cell_of[i] as usize;
            self.sorted[self.fill[c] as usize] = i as u32;
            self.fill[c] += 1;
        }
        self.pair_i.clear();
        self.pair_j.clear();
        self.shift_x.clear();
        self.shift_y.clear();
        let cut2 = cutoff * cutoff;
        let half = 0.5 * l;
        let stencil: [(isize, isize); 4] = [(1, 0), (-1, 1), (0, 1), (1, 1)];
        for cy in 0..cells {
            for cx in 0..cells {
                let c = cy * cells + cx;
                let (a0, a1) = (self.cell_start[c] as usize, self.cell_start[c + 1] as usize);
                for a in a0..a1 {
                    let i = self.sorted[a] as usize;
                    for b in a + 1..a1 {
                        self.consider(i, self.sorted[b] as usize, x, y, z, l, half, cut2);
                    }
                    for (dx, dy) in stencil {
                        let nx = (cx as isize + dx).rem_euclid(cells as isize) as usize;
                        let ny = (cy as isize + dy).rem_euclid(cells as isize) as usize;
                        let d = ny * cells + nx;
                        let (b0, b1) =
                            (self.cell_start[d] as usize, self.cell_start[d + 1] as usize);
                        for b in b0..b1 {
                            self.consider(i, self.sorted[b] as usize, x, y, z, l, half, cut2);
                        }
                    }
                }
            }
        }
        self.x0.clear();
        self.x0.extend_from_slice(x);
        self.y0.clear();
        self.y0.extend_from_slice(y);
        self.z0.clear();
        self.z0.extend_from_slice(z);
        if incidence {
            self.build_incidence(n);
        }
        self.builds += 1;
    }

    #[allow(clippy::too_many_arguments)]
    #[inline]
    fn consider(
        &mut self,
        i: usize,
        j: usize,
        x: &[f64],
        y: &[f64],
        z: &[f64],
        l: f64,
        half: f64,
        cut2: f64,
    ) {
        let mut dx = x[i] - x[j];
        let mut dy = y[i] - y[j];
        let sx = if dx > half {
            -l
        } else if dx < -half {
            l
        } else {
            0.0
        };
        let sy = if dy > half {
            -l
        } else if dy < -half {
            l
        } else {
            0.0
        };
        dx += sx;
        dy += sy;
        let dz = z[i] - z[j];
        if dx * dx + dy * dy + dz * dz < cut2 {
            self.pair_i.push(i as u32);
            self.pair_j.push(j as u32);
            self.shift_x.push(sx);
            self.shift_y.push(sy);
        }
    }

    pub(crate) fn build_incidence(&mut self, n: usize) {
        self.incident_start.clear();
        self.incident_start.resize(n + 1, 0);
        for (&i, &j) in self.pair_i.iter().zip(&self.pair_j) {
            self.incident_start[i as usize + 1] += 1;
            self.incident_start[j as usize + 1] += 1;
        }
        for k in 0..n {
            self.incident_start[k + 1] += self.incident_start[k];
        }
        self.incident.clear();
        self.incident
            .resize(self.incident_start[n] as usize, (0, 0.0));
        self.fill.clear();
        self.fill.extend_from_slice(&self.incident_start[..n]);
        for (p, (&i, &j)) in self.pair_i.iter().zip(&self.pair_j).enumerate() {
            let (i, j) = (i as usize, j as usize);
            self.incident[self.fill[i] as usize] = (p as u32, 1.0);
            self.fill[i] += 1;
            self.incident[self.fill[j] as usize] = (p as u32, -1.0);
            self.fill[j] += 1;
        }
    }

    pub(crate) fn len(&self) -> usize {
        self.pair_i.len()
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
        nl.build(&x, &y, &z, l, cut, true);
        let mut listed: Vec<(usize, usize)> = nl
            .pair_i
            .iter()
            .zip(&nl.pair_j)
            .map(|(&i, &j)| ((i as usize).min(j as usize), (i as usize).max(j as usize)))
            .collect();
        listed.sort();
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
        assert_eq!(nl.incident.len(), 2 * nl.len());
    }
}
