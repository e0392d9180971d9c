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
//! list, so the bits are those of the team of threads, which walks every pair.

use super::neighbour::NeighbourList;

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
    /// The listed pairs that can touch when no sphere is more than `displacement` from its
    /// place at the list's build (at most `half_skin`, when the list is rebuilt), in list
    /// order: those, and some of the pairs that cannot yet.
    pub(super) fn pairs(
        &mut self,
        nl: &NeighbourList,
        sigma: f64,
        half_skin: f64,
        displacement: f64,
    ) -> &[u32] {
        if self.build != Some(nl.builds) {
            self.rebuild(nl, sigma, half_skin);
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

    fn rebuild(&mut self, nl: &NeighbourList, sigma: f64, half_skin: f64) {
        let p = &nl.pairs;
        self.stride = half_skin / BATCHES as f64;
        let bin_of = |k: usize| {
            let (i, j) = (p.i[k] as usize, p.j[k] as usize);
            let dx = nl.x0[i] - nl.x0[j] + p.sx[k];
            let dy = nl.y0[i] - nl.y0[j] + p.sy[k];
            let dz = nl.z0[i] - nl.z0[j];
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
        bins.extend((0..nl.len()).map(|k| bin_of(k) as u8));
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
        self.binned.resize(nl.len(), 0);
        for (k, &b) in bins.iter().enumerate() {
            self.binned[next[b as usize]] = k as u32;
            next[b as usize] += 1;
        }
        self.bin_of_pair = bins;
        self.admitted = 0;
        self.active.clear();
        self.build = Some(nl.builds);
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
