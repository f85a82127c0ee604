//! numpy's `SeedSequence` (numpy/random/bit_generator.pyx) for one non-negative integer
//! seed, no spawn key and the default pool of four 32-bit words: the hash that turns
//! `default_rng(seed)`'s seed into the state words its bit generator starts from.

const POOL_SIZE: usize = 4;
const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;
/// Half the bits of a word.
const XSHIFT: u32 = 16;

/// The mixed entropy pool of a `SeedSequence(seed)`.
pub(super) struct SeedSequence {
    pool: [u32; POOL_SIZE],
}

impl SeedSequence {
    /// `SeedSequence(seed)`: the seed split into 32-bit words, lowest first, mixed into the
    /// pool (`mix_entropy`). A `u64` has at most two words, fewer than the pool holds, so
    /// numpy's last step (mixing in entropy words beyond the pool size) never applies.
    pub(super) fn new(seed: u64) -> Self {
        let entropy = seed_words(seed);
        let mut hash_const = INIT_A;
        let mut pool = [0u32; POOL_SIZE];
        for (i, word) in pool.iter_mut().enumerate() {
            *word = hashmix(entropy.get(i).copied().unwrap_or(0), &mut hash_const);
        }
        for src in 0..POOL_SIZE {
            for dst in 0..POOL_SIZE {
                if src != dst {
                    pool[dst] = mix(pool[dst], hashmix(pool[src], &mut hash_const));
                }
            }
        }
        Self { pool }
    }

    /// `generate_state(4, np.uint64)`: eight 32-bit words drawn cyclically from the pool,
    /// paired little-endian (low word first) into four 64-bit words.
    pub(super) fn generate_state_u64x4(&self) -> [u64; 4] {
        let mut hash_const = INIT_B;
        let mut words = [0u32; 2 * 4];
        for (i, out) in words.iter_mut().enumerate() {
            let mut value = self.pool[i % POOL_SIZE] ^ hash_const;
            hash_const = hash_const.wrapping_mul(MULT_B);
            value = value.wrapping_mul(hash_const);
            *out = value ^ (value >> XSHIFT);
        }
        std::array::from_fn(|k| u64::from(words[2 * k]) | (u64::from(words[2 * k + 1]) << 32))
    }
}

/// numpy's `_int_to_uint32_array`: the seed's 32-bit words, lowest first; zero is `[0]`.
fn seed_words(seed: u64) -> Vec<u32> {
    let low = seed as u32;
    let high = (seed >> 32) as u32;
    if high == 0 {
        vec![low]
    } else {
        vec![low, high]
    }
}

/// numpy's `hashmix`; the multiplier advances with every call.
fn hashmix(value: u32, hash_const: &mut u32) -> u32 {
    let mut value = value ^ *hash_const;
    *hash_const = hash_const.wrapping_mul(MULT_A);
    value = value.wrapping_mul(*hash_const);
    value ^ (value >> XSHIFT)
}

/// numpy's `mix` of two pool words.
fn mix(x: u32, y: u32) -> u32 {
    let result = MIX_MULT_L
        .wrapping_mul(x)
        .wrapping_sub(MIX_MULT_R.wrapping_mul(y));
    result ^ (result >> XSHIFT)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_splits_into_words_lowest_first() {
        assert_eq!(seed_words(0), vec![0]);
        assert_eq!(seed_words(42), vec![42]);
        assert_eq!(seed_words((1 << 32) + 7), vec![7, 1]);
    }

    #[test]
    fn state_words_match_numpy() {
        // np.random.SeedSequence(42).generate_state(4, np.uint64)
        assert_eq!(
            SeedSequence::new(42).generate_state_u64x4(),
            [
                0x9f1e_2e6d_cd54_0ab7,
                0xd578_73dc_79fb_94b6,
                0x7d28_2a1b_64d4_20b7,
                0x3365_7971_4692_d5ff
            ]
        );
    }
}
