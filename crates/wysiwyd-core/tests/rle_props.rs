//! COCO RLE round trips on random masks (proptest): mask -> runs -> mask and
//! mask -> compressed string -> mask, for any size from 1x1 (1xN and Nx1
//! included) and empty, full, sparse and dense masks; any runs that cover
//! the image decode to the same mask from both forms.

use proptest::prelude::*;
use wysiwyd_core::masks::rle::counts_to_string;
use wysiwyd_core::masks::{decode_compressed, decode_counts, encode_compressed, encode_counts, Mask};

/// Pixels of a `w` x `h` image: all off, all on, or set with probability 1/8 or 1/2.
fn pixels(w: u32, h: u32) -> impl Strategy<Value = Vec<bool>> {
    let n = (w * h) as usize;
    prop_oneof![
        Just(vec![false; n]),
        Just(vec![true; n]),
        proptest::collection::vec(proptest::bool::weighted(0.125), n),
        proptest::collection::vec(any::<bool>(), n),
    ]
}

/// An image size (width, height) with its pixels; one side is 1 a third of the time.
fn image() -> impl Strategy<Value = (u32, u32, Vec<bool>)> {
    prop_oneof![(1u32..=40, 1u32..=40), (Just(1u32), 1u32..=64), (1u32..=64, Just(1u32))]
        .prop_flat_map(|(w, h)| (Just(w), Just(h), pixels(w, h)))
}

fn ok(r: wysiwyd_core::error::Result<Mask>) -> Mask {
    r.unwrap_or_else(|e| panic!("{e}"))
}

proptest! {
    // No failure files in the source tree: a failing case is printed.
    #![proptest_config(ProptestConfig { cases: 256, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn masks_round_trip_through_both_forms((w, h, bits) in image()) {
        let mask = ok(Mask::from_crop(0, 0, w, h, bits.clone())).tightened();
        let counts = encode_counts(&mask, w, h);
        // pycocotools' form: runs start with 0s, and only the first may be empty.
        prop_assert_eq!(counts.iter().map(|&c| u64::from(c)).sum::<u64>(), u64::from(w) * u64::from(h));
        prop_assert!(counts.iter().skip(1).all(|&c| c > 0), "{:?}", counts);
        prop_assert_eq!(counts.iter().skip(1).step_by(2).sum::<u32>() as usize, bits.iter().filter(|&&b| b).count());
        prop_assert_eq!(&ok(decode_counts(h, w, &counts)), &mask);
        let s = encode_compressed(&mask, w, h);
        prop_assert_eq!(&s, &counts_to_string(&counts));
        prop_assert_eq!(&ok(decode_compressed(h, w, &s)), &mask);
        for y in 0..h {
            for x in 0..w {
                prop_assert_eq!(mask.contains(x.into(), y.into()), bits[(y * w + x) as usize]);
            }
        }
    }

    /// Runs as a client may send them (empty runs anywhere): both forms
    /// decode to one mask, whose runs are the canonical ones.
    #[test]
    fn any_covering_runs_decode_alike_in_both_forms(
        w in 1u32..=30,
        h in 1u32..=30,
        runs in proptest::collection::vec(0u32..12, 0..80),
    ) {
        let total = w * h;
        let mut counts = Vec::new();
        let mut left = total;
        for r in runs {
            let r = r.min(left);
            counts.push(r);
            left -= r;
        }
        counts.push(left);
        let mask = ok(decode_counts(h, w, &counts));
        prop_assert_eq!(&ok(decode_compressed(h, w, &counts_to_string(&counts))), &mask);
        let ones: u32 = counts.iter().skip(1).step_by(2).sum();
        prop_assert_eq!(mask.pixel_count(), ones as usize);
        let again = encode_counts(&mask, w, h);
        prop_assert_eq!(&ok(decode_counts(h, w, &again)), &mask);
    }
}
