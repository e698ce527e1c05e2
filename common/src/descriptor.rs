//! Binary ORB descriptors, as the agent extracts them and the server matches and clusters them.

/// A 256-bit ORB descriptor.
pub type Descriptor = [u8; 32];

/// Hamming distance between two descriptors (number of differing bits, 0 to 256).
#[inline]
pub fn hamming(a: &Descriptor, b: &Descriptor) -> u32 {
    let mut d = 0;
    for i in 0..4 {
        let x = u64::from_le_bytes(std::array::from_fn(|j| a[8 * i + j]));
        let y = u64::from_le_bytes(std::array::from_fn(|j| b[8 * i + j]));
        d += (x ^ y).count_ones();
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hamming_counts_bits() {
        let a = [0u8; 32];
        let mut b = [0u8; 32];
        b[0] = 0b1011;
        b[31] = 0x80;
        assert_eq!(hamming(&a, &b), 4);
        assert_eq!(hamming(&b, &b), 0);
        assert_eq!(hamming(&a, &[0xff; 32]), 256);
    }
}
