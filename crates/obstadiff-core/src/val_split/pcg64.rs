//! numpy's `PCG64` bit generator (numpy/random/src/pcg64/pcg64.h, numpy/random/_pcg64.pyx):
//! a 128-bit linear congruential generator with the XSL-RR output, seeded the way
//! `PCG64(SeedSequence(seed))` seeds it, and numpy's 32-bit draws that use each 64-bit
//! output twice (low half first).

use super::seed_sequence::SeedSequence;

/// PCG's default 128-bit multiplier.
const MULTIPLIER: u128 = (2_549_297_995_355_413_924u128 << 64) | 4_865_540_595_714_422_341;

/// The generator's state plus the buffered upper half of the last 64-bit draw.
pub(super) struct Pcg64 {
    state: u128,
    inc: u128,
    /// `has_uint32` / `uinteger` of numpy's `pcg64_state`.
    buffered: Option<u32>,
}

impl Pcg64 {
    /// `PCG64(SeedSequence(seed))`: the four state words give `initstate` (words 0, 1) and
    /// `initseq` (words 2, 3), high word first, as `pcg64_set_seed` reads them; then
    /// `pcg_setseq_128_srandom_r`'s two-step start.
    pub(super) fn from_seed(seed: u64) -> Self {
        let words = SeedSequence::new(seed).generate_state_u64x4();
        let initstate = (u128::from(words[0]) << 64) | u128::from(words[1]);
        let initseq = (u128::from(words[2]) << 64) | u128::from(words[3]);
        let mut rng = Self {
            state: 0,
            inc: (initseq << 1) | 1,
            buffered: None,
        };
        rng.step();
        rng.state = rng.state.wrapping_add(initstate);
        rng.step();
        rng
    }

    fn step(&mut self) {
        self.state = self.state.wrapping_mul(MULTIPLIER).wrapping_add(self.inc);
    }

    /// `pcg64_next64`: advance, then XSL-RR of the new state. Leaves the 32-bit buffer alone.
    pub(super) fn next_u64(&mut self) -> u64 {
        self.step();
        let xored = ((self.state >> 64) as u64) ^ (self.state as u64);
        xored.rotate_right((self.state >> 122) as u32)
    }

    /// `pcg64_next32`: the buffered upper half if there is one, else the lower half of a
    /// fresh 64-bit draw, keeping its upper half for the next call.
    pub(super) fn next_u32(&mut self) -> u32 {
        if let Some(upper) = self.buffered.take() {
            return upper;
        }
        let next = self.next_u64();
        self.buffered = Some((next >> 32) as u32);
        next as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_draws_match_numpy() {
        // np.random.PCG64(seed).random_raw(n)
        let mut rng = Pcg64::from_seed(42);
        let raw = [
            14_276_969_152_011_380_360,
            8_095_878_257_575_067_585,
            15_838_336_090_824_644_132,
        ];
        for expected in raw {
            assert_eq!(rng.next_u64(), expected);
        }
        let mut rng = Pcg64::from_seed((1 << 32) + 7);
        assert_eq!(rng.next_u64(), 14_206_593_023_844_375_757);
        assert_eq!(rng.next_u64(), 2_064_693_230_803_885_548);
    }

    #[test]
    fn a_32_bit_draw_uses_each_64_bit_output_twice_low_half_first() {
        let mut rng = Pcg64::from_seed(42);
        let first: u64 = 14_276_969_152_011_380_360;
        assert_eq!(rng.next_u32(), first as u32);
        assert_eq!(rng.next_u32(), (first >> 32) as u32);
        assert_eq!(rng.next_u32(), 8_095_878_257_575_067_585u64 as u32);
    }
}
