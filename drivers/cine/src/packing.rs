//! Packed 10- and 12-bit samples: one big-endian bit stream over the whole image, each sample
//! most significant bit first, rows following each other with no padding (a row may end
//! inside a byte). That is how pims (`_ten2sixteen`, `_twelve2sixteen`) and pycine
//! (`unpack_10bit`, `unpack_12bit`) unpack them; neither reads a partial last group, so the
//! writer only packs images whose sample count fills whole groups.

/// Bytes that `n` samples of `bits` bits take, the last byte padded.
pub(crate) fn packed_len(n: u64, bits: u8) -> u64 {
    (n * u64::from(bits)).div_ceil(8)
}

/// Samples per packing group (the fewest that end on a byte): 4 for 10 bits, 2 for 12.
pub(crate) fn group(bits: u8) -> u32 {
    8 / gcd(8, u32::from(bits))
}

fn gcd(a: u32, b: u32) -> u32 {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// The first `n` samples of the stream in `raw`, which holds at least [`packed_len`] bytes.
/// Whole groups of 10 and 12 bits are unpacked a group at a time (a lab frame is a million
/// samples, read at the camera's rate); the rest, and other depths, bit by bit.
pub(crate) fn unpack(raw: &[u8], bits: u8, n: usize) -> Vec<u16> {
    let mut out = Vec::with_capacity(n);
    let done = match bits {
        12 => {
            let groups = n / 2;
            for c in raw[..3 * groups].chunks_exact(3) {
                let (b0, b1, b2) = (u16::from(c[0]), u16::from(c[1]), u16::from(c[2]));
                out.push((b0 << 4) | (b1 >> 4));
                out.push(((b1 & 0x0f) << 8) | b2);
            }
            3 * groups
        }
        10 => {
            let groups = n / 4;
            for c in raw[..5 * groups].chunks_exact(5) {
                let [b0, b1, b2, b3, b4] = [c[0], c[1], c[2], c[3], c[4]].map(u16::from);
                out.push((b0 << 2) | (b1 >> 6));
                out.push(((b1 & 0x3f) << 4) | (b2 >> 4));
                out.push(((b2 & 0x0f) << 6) | (b3 >> 2));
                out.push(((b3 & 0x03) << 8) | b4);
            }
            5 * groups
        }
        _ => 0,
    };
    // Whole groups end on a byte, so the rest of the stream starts at `done`.
    let rest = n - out.len();
    out.extend(unpack_bits(&raw[done..], bits, rest));
    out
}

/// The first `n` samples of the stream in `raw`, bit by bit.
fn unpack_bits(raw: &[u8], bits: u8, n: usize) -> Vec<u16> {
    let bits = u32::from(bits);
    let mask = (1u32 << bits) - 1;
    let mut out = Vec::with_capacity(n);
    let (mut acc, mut have) = (0u32, 0u32);
    let mut bytes = raw.iter();
    while out.len() < n {
        while have < bits {
            let b = bytes.next().expect("packed_len bytes hold n samples");
            acc = (acc << 8) | u32::from(*b);
            have += 8;
        }
        have -= bits;
        out.push(((acc >> have) & mask) as u16);
        acc &= (1 << have) - 1;
    }
    out
}

/// Appends `samples`, each below `2^bits`, to `out` as one stream; a last partial byte is
/// filled with zero bits.
pub(crate) fn pack(samples: impl IntoIterator<Item = u16>, bits: u8, out: &mut Vec<u8>) {
    let bits = u32::from(bits);
    let (mut acc, mut have) = (0u32, 0u32);
    for s in samples {
        acc = (acc << bits) | u32::from(s);
        have += bits;
        while have >= 8 {
            have -= 8;
            out.push((acc >> have) as u8);
        }
        acc &= (1 << have) - 1;
    }
    if have > 0 {
        out.push((acc << (8 - have)) as u8);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bytes and values pims' `_ten2sixteen` and pycine's `unpack_10bit` agree on (run on
    /// these bytes with pims 0.7 and pycine-lite 0.4.0).
    const P10_BYTES: [u8; 15] = [
        0x12, 0x34, 0x56, 0x78, 0x9A, 0xFF, 0xFF, 0xFF, 0xFF, 0xFF, 0x80, 0x20, 0x08, 0x02, 0x01,
    ];
    const P10_VALUES: [u16; 12] = [
        72, 837, 414, 154, 1023, 1023, 1023, 1023, 512, 512, 512, 513,
    ];
    /// Likewise from `_twelve2sixteen` and `unpack_12bit`.
    const P12_BYTES: [u8; 12] = [
        0x12, 0x34, 0x56, 0xFF, 0xFF, 0xFF, 0xAB, 0xCD, 0xEF, 0x00, 0x10, 0x01,
    ];
    const P12_VALUES: [u16; 8] = [291, 1110, 4095, 4095, 2748, 3567, 1, 1];

    #[test]
    fn known_bytes_unpack_to_the_values_pims_and_pycine_give() {
        assert_eq!(unpack(&P10_BYTES, 10, 12), P10_VALUES);
        assert_eq!(unpack(&P12_BYTES, 12, 8), P12_VALUES);
    }

    #[test]
    fn packing_inverts_unpacking() {
        let mut b = Vec::new();
        pack(P10_VALUES, 10, &mut b);
        assert_eq!(b, P10_BYTES);
        b.clear();
        pack(P12_VALUES, 12, &mut b);
        assert_eq!(b, P12_BYTES);
    }

    #[test]
    fn whole_groups_unpack_as_the_bit_stream_does() {
        // Every sample count up to three groups past a multiple, so that the tail after the
        // whole groups takes every length.
        let mut x = 0x9e37_79b9_u32;
        for bits in [10u8, 12] {
            for n in 0..40usize {
                let samples: Vec<u16> = (0..n)
                    .map(|_| {
                        x ^= x << 13;
                        x ^= x >> 17;
                        x ^= x << 5;
                        (x >> 7) as u16 & ((1 << bits) - 1)
                    })
                    .collect();
                let mut b = Vec::new();
                pack(samples.iter().copied(), bits, &mut b);
                assert_eq!(unpack(&b, bits, n), samples, "{bits} bits, {n} samples");
                assert_eq!(
                    unpack_bits(&b, bits, n),
                    samples,
                    "{bits} bits, {n} samples"
                );
            }
        }
    }

    #[test]
    fn a_partial_last_group_pads_its_byte_with_zeros() {
        let mut b = Vec::new();
        pack([1023, 1], 10, &mut b);
        assert_eq!(b, [0xFF, 0xC0, 0x10]);
        assert_eq!(packed_len(2, 10), 3);
        assert_eq!(unpack(&b, 10, 2), [1023, 1]);
        assert_eq!((group(10), group(12), group(8), group(16)), (4, 2, 1, 1));
        assert_eq!((packed_len(15, 8), packed_len(3, 16)), (15, 6));
    }
}
