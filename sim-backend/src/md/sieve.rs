//! Which listed pairs can touch yet, so that the serial pair loop skips the rest.
//!
//! A pair is listed when its spheres were closer than (1 + skin) sigma at the last rebuild, and
//! the list is rebuilt once a sphere has moved skin/2 from where it was then. When no sphere is
//! further than D from its place at the rebuild, a pair's distance is at least r0 - 2 D (r0:
//! its distance at the rebuild), so it cannot touch before D exceeds its half gap
//! (r0 - sigma) / 2. At the paper's density a sphere
//! has half a listed pair and 0.03 contacts: most listed pairs are a gap of a few per cent of
//! sigma apart and stay out of the loop for most of a list's life.
//!
//! The pairs let in are walked in list order, and a pair left out is one whose force would
//! have been none: the sums are the same additions in the same order as a walk over the whole
//! list. The team of threads sieves each thread's own pairs (those touching its spheres) the
//! same way, so every thread count gives the bits of the full walk.

use super::neighbour::NeighbourList;

/// What the sieve reads of a list: its pairs and the positions at its build, `build` naming
/// the build (a sieve bins its pairs again when it changes).
#[derive(Clone, Copy)]
pub(super) struct ListView<'a> {
    pub(super) build: u64,
    pub(super) i: &'a [u32],
    pub(super) j: &'a [u32],
    pub(super) sx: &'a [f64],
    pub(super) sy: &'a [f64],
    pub(super) x0: &'a [f64],
    pub(super) y0: &'a [f64],
    pub(super) z0: &'a [f64],
}

impl NeighbourList {
    pub(super) fn view(&self) -> ListView<'_> {
        ListView {
            build: self.builds,
            i: &self.pairs.i,
            j: &self.pairs.j,
            sx: &self.pairs.sx,
            sy: &self.pairs.sy,
            x0: &self.x0,
            y0: &self.y0,
            z0: &self.z0,
        }
    }
}

/// Added to D before a half gap is compared with it: far above the rounding of the
/// distances (1e-16 of sigma), far below any gap that matters.
const MARGIN_OF_SIGMA: f64 = 1e-9;

/// Batches in which pairs are let in over a list's life (D growing to half the skin):
/// pairs are binned by half gap into this many bins of half_skin / BATCHES (and one for pairs
/// already touching), and a bin comes in whole once D passes its lower edge.
const BATCHES: usize = 6;

#[derive(Debug, Clone, Default)]
pub(super) struct Sieve {
    /// The list build this is for (`NeighbourList::builds`); `None` before the first.
    build: Option<u64>,
    /// The pairs, bin by bin, each bin in list order; `starts[b]..starts[b + 1]` is bin b.
    binned: Vec<u32>,
    starts: [usize; BATCHES + 2],
    /// Bins let in.
    admitted: usize,
    /// Width of a bin.
    stride: f64,
    /// The pairs let in, in list order.
    active: Vec<u32>,
    /// Scratch: the merge's output, and each pair's bin at the build.
    merged: Vec<u32>,
    bin_of_pair: Vec<u8>,
}

impl Sieve {
    /// The listed pairs (of `among`, ascending pair numbers, when given) that can touch when
    /// no sphere is more than `displacement` from its place at the list's build (at most
    /// `half_skin`, when the list is rebuilt), in list order: those, and some of the pairs
    /// that cannot yet. `among` must be the same for one build.
    pub(super) fn pairs(
        &mut self,
        list: &ListView,
        among: Option<&[u32]>,
        sigma: f64,
        half_skin: f64,
        displacement: f64,
    ) -> &[u32] {
        if self.build != Some(list.build) {
            self.rebuild(list, among, sigma, half_skin);
        }
        let needed = displacement + MARGIN_OF_SIGMA * sigma;
        // Bin b >= 1 holds half gaps in ((b - 1) stride, b stride]: it is needed once D passes
        // (b - 1) stride. A bin let in stays in until the next build, whatever D does later.
        while self.admitted < BATCHES + 1
            && (self.admitted == 0 || (self.admitted - 1) as f64 * self.stride < needed)
        {
            let bin = &self.binned[self.starts[self.admitted]..self.starts[self.admitted + 1]];
            merge(&self.active, bin, &mut self.merged);
            std::mem::swap(&mut self.active, &mut self.merged);
            self.admitted += 1;
        }
        &self.active
    }

    fn rebuild(&mut self, p: &ListView, among: Option<&[u32]>, sigma: f64, half_skin: f64) {
        self.stride = half_skin / BATCHES as f64;
        let bin_of = |k: usize| {
            let (i, j) = (p.i[k] as usize, p.j[k] as usize);
            let dx = p.x0[i] - p.x0[j] + p.sx[k];
            let dy = p.y0[i] - p.y0[j] + p.sy[k];
            let dz = p.z0[i] - p.z0[j];
            let gap = 0.5 * ((dx * dx + dy * dy + dz * dz).sqrt() - sigma);
            // A listed pair's half gap is at most half the skin; rounding may put one a hair
            // above, into the last bin still.
            if gap <= 0.0 {
                0
            } else {
                ((gap / self.stride).ceil() as usize).clamp(1, BATCHES)
            }
        };
        let mut bins = std::mem::take(&mut self.bin_of_pair);
        bins.clear();
        let pairs = among.map_or(p.i.len(), <[u32]>::len);
        let pair = |n: usize| among.map_or(n, |a| a[n] as usize);
        bins.extend((0..pairs).map(|n| bin_of(pair(n)) as u8));
        let mut counts = [0usize; BATCHES + 1];
        for &b in &bins {
            counts[b as usize] += 1;
        }
        self.starts[0] = 0;
        for (b, count) in counts.iter().enumerate() {
            self.starts[b + 1] = self.starts[b] + count;
        }
        let mut next = self.starts;
        self.binned.clear();
        self.binned.resize(pairs, 0);
        for (n, &b) in bins.iter().enumerate() {
            self.binned[next[b as usize]] = pair(n) as u32;
            next[b as usize] += 1;
        }
        self.bin_of_pair = bins;
        self.admitted = 0;
        self.active.clear();
        self.build = Some(p.build);
    }
}

/// `a` and `b`, both ascending and disjoint, merged into `out`.
fn merge(a: &[u32], b: &[u32], out: &mut Vec<u32>) {
    out.clear();
    out.reserve(a.len() + b.len());
    let (mut i, mut j) = (0, 0);
    while i < a.len() && j < b.len() {
        if a[i] < b[j] {
            out.push(a[i]);
            i += 1;
        } else {
            out.push(b[j]);
            j += 1;
        }
    }
    out.extend_from_slice(&a[i..]);
    out.extend_from_slice(&b[j..]);
}

#[cfg(test)]
mod tests {
    use super::merge;

    #[test]
    fn merging_keeps_the_order() {
        let mut out = Vec::new();
        merge(&[1, 4, 9], &[0, 5, 10, 11], &mut out);
        assert_eq!(out, vec![0, 1, 4, 5, 9, 10, 11]);
        merge(&[], &[3], &mut out);
        assert_eq!(out, vec![3]);
    }
}
