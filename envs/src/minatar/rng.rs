use rand_mt::Mt;

/// The draws of numpy's legacy `RandomState` (MT19937) that MinAtar makes, bit for bit.
pub(crate) struct LegacyRandom(Mt);

impl LegacyRandom {
    /// Seeds below 2^32 are `RandomState(seed)`. numpy rejects larger integer seeds; they map to the
    /// array seed `RandomState([seed & 0xFFFF_FFFF, seed >> 32])`, which numpy accepts, so every `u64`
    /// seed has a reproducible Python counterpart.
    pub(crate) fn new(seed: u64) -> Self {
        match u32::try_from(seed) {
            Ok(small) => LegacyRandom(Mt::new(small)),
            Err(_) => LegacyRandom(Mt::new_with_key([seed as u32, (seed >> 32) as u32])),
        }
    }

    /// `rand()`: a double in [0, 1) built from the top 53 bits of two outputs.
    pub(crate) fn rand(&mut self) -> f64 {
        let high = self.0.next_u32() >> 5;
        let low = self.0.next_u32() >> 6;
        (f64::from(high) * 67_108_864.0 + f64::from(low)) / 9_007_199_254_740_992.0
    }

    /// Legacy `randint(low, high)`, `high` exclusive: masked rejection sampling of `high - 1 - low`,
    /// which draws nothing when the range holds a single value.
    pub(crate) fn randint(&mut self, low: i32, high: i32) -> i32 {
        let span = high.abs_diff(low) - 1;
        if span == 0 {
            return low;
        }
        let mask = u32::MAX >> span.leading_zeros();
        loop {
            let v = self.0.next_u32() & mask;
            if v <= span {
                return low + v as i32;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::LegacyRandom;

    // Expected values printed by numpy 2.4.6 in the project venv, e.g.
    // `.venv/bin/python -c "import numpy as np; r = np.random.RandomState(0); print([repr(r.rand()) for _ in range(3)])"`.

    #[test]
    fn rand_matches_numpy() {
        let mut r = LegacyRandom::new(0);
        assert_eq!(r.rand(), 0.5488135039273248);
        assert_eq!(r.rand(), 0.7151893663724195);
        assert_eq!(r.rand(), 0.6027633760716439);
    }

    #[test]
    fn randint_matches_numpy() {
        // RandomState(0): [r.randint(2) for _ in range(16)]
        let mut r = LegacyRandom::new(0);
        let coin: Vec<i32> = (0..16).map(|_| r.randint(0, 2)).collect();
        assert_eq!(coin, [0, 1, 1, 0, 1, 1, 1, 1, 1, 1, 1, 0, 0, 1, 0, 0]);

        // RandomState(1): list(r.randint(1, 6, 8)), then r.rand(2)
        let mut r = LegacyRandom::new(1);
        let speeds: Vec<i32> = (0..8).map(|_| r.randint(1, 6)).collect();
        assert_eq!(speeds, [4, 5, 1, 2, 4, 1, 1, 2]);
        assert_eq!(r.rand(), 0.1862602113776709);
        assert_eq!(r.rand(), 0.34556072704304774);

        // RandomState(2): [r.randint(1, 9) for _ in range(10)]
        let mut r = LegacyRandom::new(2);
        let rows: Vec<i32> = (0..10).map(|_| r.randint(1, 9)).collect();
        assert_eq!(rows, [1, 8, 6, 1, 7, 4, 3, 4, 1, 8]);

        // RandomState(3): [r.randint(5) for _ in range(10)], r.randint(1) (no draw), r.rand()
        let mut r = LegacyRandom::new(3);
        let slots: Vec<i32> = (0..10).map(|_| r.randint(0, 5)).collect();
        assert_eq!(slots, [2, 0, 1, 3, 0, 0, 0, 3, 2, 3]);
        assert_eq!(r.randint(0, 1), 0);
        assert_eq!(r.rand(), 0.12558531046383625);
    }

    #[test]
    fn extreme_seeds_match_numpy() {
        // RandomState(4294967295): r.rand(), r.randint(7)
        let mut r = LegacyRandom::new(u64::from(u32::MAX));
        assert_eq!(r.rand(), 0.0976320289940138);
        assert_eq!(r.randint(0, 7), 4);

        // Seed 2^32 + 5 stands for RandomState([5, 1]): r.rand(), r.randint(1, 9)
        let mut r = LegacyRandom::new((1 << 32) + 5);
        assert_eq!(r.rand(), 0.15727238718789782);
        assert_eq!(r.randint(1, 9), 6);
    }
}
