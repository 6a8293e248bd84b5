//! Frame seeds. Each split draws from its own stream: a frame's seed is a
//! hash of (split salt, dataset seed, frame index), so no train frame can
//! reproduce a test frame whatever seeds the two runs were given, and the
//! test split is named by (split = test, seed, index) alone.

use rand_chacha::rand_core::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Which seed stream a frame comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default, clap::ValueEnum)]
pub enum Split {
    #[default]
    Train,
    Val,
    Test,
}

impl Split {
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    /// Salt of the split's stream. Fixed forever: changing it renames every frame.
    fn salt(self) -> u64 {
        match self {
            Split::Train => 0x7472_6169_6e00_0001,
            Split::Val => 0x7661_6c00_0000_0002,
            Split::Test => 0x7465_7374_0000_0003,
        }
    }
}

/// SplitMix64 finaliser: a bijective 64-bit mixer, so distinct inputs give distinct outputs.
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of frame `index` of the dataset `(split, seed)`.
pub fn frame_seed(split: Split, seed: u64, index: u32) -> u64 {
    mix64(mix64(mix64(split.salt()) ^ seed) ^ u64::from(index))
}

/// Independent generators for the parts of one frame (layout, lidar, masks),
/// so that e.g. changing the lidar model does not move the objects.
pub fn stream(frame_seed: u64, purpose: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(mix64(frame_seed ^ mix64(purpose)))
}

pub const STREAM_LAYOUT: u64 = 1;
pub const STREAM_LIDAR: u64 = 2;
pub const STREAM_MASKS: u64 = 3;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_and_indices_give_distinct_seeds() {
        let mut seen = std::collections::BTreeSet::new();
        for split in [Split::Train, Split::Val, Split::Test] {
            for seed in 0..4 {
                for i in 0..50 {
                    assert!(seen.insert(frame_seed(split, seed, i)));
                }
            }
        }
        assert_eq!(frame_seed(Split::Test, 7, 3), frame_seed(Split::Test, 7, 3));
    }
}
