//! numpy's legacy `RandomState` (MT19937), bit for bit: each dm_control task owns one, seeded once with
//! an integer, and every reset draws from it in sequence (docs/environments.md#task-rng).

const N: usize = 624;
const M: usize = 397;

/// `np.random.RandomState(seed)` for an integer seed.
#[derive(Clone)]
pub struct RandomState {
    mt: [u32; N],
    pos: usize,
    /// The second value of the last polar Box-Muller pair; numpy keeps it across other draws.
    gauss: Option<f64>,
}

impl std::fmt::Debug for RandomState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RandomState")
            .field("pos", &self.pos)
            .field("gauss", &self.gauss)
            .finish()
    }
}

impl RandomState {
    /// numpy seeds an int with `init_genrand` (not `init_by_array`); the first draw regenerates the block.
    pub fn new(seed: u32) -> Self {
        let mut mt = [0u32; N];
        mt[0] = seed;
        for i in 1..N {
            let p = mt[i - 1];
            mt[i] = 1_812_433_253u32
                .wrapping_mul(p ^ (p >> 30))
                .wrapping_add(i as u32);
        }
        RandomState {
            mt,
            pos: N,
            gauss: None,
        }
    }

    /// The whole state as words (for checkpoints): the 624 MT words, the position, and the kept
    /// Gaussian (a flag and the f64's two halves).
    pub fn to_words(&self) -> Vec<u32> {
        let mut w = self.mt.to_vec();
        w.push(self.pos as u32);
        let g = self.gauss.map(f64::to_bits);
        w.push(g.is_some() as u32);
        let bits = g.unwrap_or(0);
        w.push(bits as u32);
        w.push((bits >> 32) as u32);
        w
    }

    /// The inverse of [`RandomState::to_words`]; None if the words are not a state.
    pub fn from_words(w: &[u32]) -> Option<Self> {
        if w.len() != N + 4 || w[N] as usize > N || w[N + 1] > 1 {
            return None;
        }
        let mut mt = [0u32; N];
        mt.copy_from_slice(&w[..N]);
        let bits = w[N + 2] as u64 | ((w[N + 3] as u64) << 32);
        Some(RandomState {
            mt,
            pos: w[N] as usize,
            gauss: (w[N + 1] == 1).then(|| f64::from_bits(bits)),
        })
    }

    fn regenerate(&mut self) {
        const UPPER: u32 = 0x8000_0000;
        const LOWER: u32 = 0x7fff_ffff;
        const MATRIX_A: u32 = 0x9908_b0df;
        for i in 0..N {
            let y = (self.mt[i] & UPPER) | (self.mt[(i + 1) % N] & LOWER);
            let mag = if y & 1 == 1 { MATRIX_A } else { 0 };
            self.mt[i] = self.mt[(i + M) % N] ^ (y >> 1) ^ mag;
        }
        self.pos = 0;
    }

    /// One tempered 32-bit output.
    pub fn next_u32(&mut self) -> u32 {
        if self.pos >= N {
            self.regenerate();
        }
        let mut y = self.mt[self.pos];
        self.pos += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^ (y >> 18)
    }

    /// `random_sample()`: a 53-bit double in [0, 1) from two outputs.
    pub fn random_sample(&mut self) -> f64 {
        let a = (self.next_u32() >> 5) as f64;
        let b = (self.next_u32() >> 6) as f64;
        (a * 67_108_864.0 + b) / 9_007_199_254_740_992.0
    }

    /// `uniform(low, high)`: `low + (high - low) * random_sample()`, the width computed first.
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        let width = high - low;
        low + width * self.random_sample()
    }

    /// Legacy `standard_normal()`: polar Box-Muller, returning `f*x2` and caching `f*x1`.
    pub fn standard_normal(&mut self) -> f64 {
        if let Some(g) = self.gauss.take() {
            return g;
        }
        loop {
            let x1 = 2.0 * self.random_sample() - 1.0;
            let x2 = 2.0 * self.random_sample() - 1.0;
            let r2 = x1 * x1 + x2 * x2;
            if r2 < 1.0 && r2 != 0.0 {
                let f = (-2.0 * r2.ln() / r2).sqrt();
                self.gauss = Some(f * x1);
                return f * x2;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn state_words_roundtrip() {
        let mut a = RandomState::new(7);
        for _ in 0..700 {
            a.next_u32();
        }
        a.standard_normal();
        let mut b = RandomState::from_words(&a.to_words()).unwrap();
        for _ in 0..1000 {
            assert_eq!(a.next_u32(), b.next_u32());
        }
        assert_eq!(a.standard_normal(), b.standard_normal());
        assert!(RandomState::from_words(&[1, 2, 3]).is_none());
    }
    use super::*;

    #[test]
    fn u32_and_doubles_match_numpy() {
        // docs/environments.md#task-rng test vectors (numpy: RandomState(0).randint /
        // random_sample).
        let mut r = RandomState::new(0);
        assert_eq!(
            [r.next_u32(), r.next_u32(), r.next_u32()],
            [2357136044, 2546248239, 3071714933]
        );
        let mut r = RandomState::new(0);
        let v: Vec<f64> = (0..3).map(|_| r.random_sample()).collect();
        assert_eq!(
            v,
            [0.5488135039273248, 0.7151893663724195, 0.6027633760716439]
        );
        // numpy 2.4.6: np.random.RandomState(4294967295).random_sample(3).tolist()
        let mut r = RandomState::new(u32::MAX);
        let v: Vec<f64> = (0..3).map(|_| r.random_sample()).collect();
        assert_eq!(
            v,
            [0.0976320289940138, 0.9123828453026218, 0.78903530185164]
        );
    }

    #[test]
    fn uniform_and_normal_match_numpy() {
        // numpy 2.4.6: r = np.random.RandomState(12345); r.uniform(-3.5, 2.25, 3).tolist();
        // r.standard_normal(5).tolist(); r.uniform(0, 1); r.standard_normal()
        let mut r = RandomState::new(12345);
        let u: Vec<f64> = (0..3).map(|_| r.uniform(-3.5, 2.25)).collect();
        assert_eq!(
            u,
            [1.8452925336986006, -1.680840561154731, -2.4424668328567067]
        );
        let n: Vec<f64> = (0..5).map(|_| r.standard_normal()).collect();
        assert_eq!(
            n,
            [
                0.3161600083562148,
                -1.379198002097078,
                0.4505544213927303,
                0.09267328907707292,
                1.2481328397922449
            ]
        );
        // The cached Gaussian survives the uniform draw in between.
        assert_eq!(r.uniform(0.0, 1.0), 0.6535698708517353);
        assert_eq!(r.standard_normal(), 0.7681007095819123);
    }

    #[test]
    fn gaussian_cache_survives_other_draws() {
        // numpy 2.4.6: r = np.random.RandomState(1); r.randn(3).tolist(); r.uniform(-1, 1); r.randn(2).tolist()
        let mut r = RandomState::new(1);
        let a: Vec<f64> = (0..3).map(|_| r.standard_normal()).collect();
        assert_eq!(
            a,
            [1.6243453636632417, -0.6117564136500754, -0.5281717522634557]
        );
        assert_eq!(r.uniform(-1.0, 1.0), -0.20646505153866013);
        assert_eq!(r.standard_normal(), -1.0729686221561705);
        assert_eq!(r.standard_normal(), -2.363468604780012);
    }
}
