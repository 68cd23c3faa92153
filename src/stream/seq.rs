//! The seq rules of a stream, as a pure function: what a frame with a requested seq does to a
//! stream whose last frame had seq `last`. The store applies the decision; nothing else decides.
//!
//! A seq must grow. The last seq again with the same frame is a retry: the earlier reply,
//! nothing stepped; with another frame it is refused, since that frame would be dropped unseen.
//! An older seq is refused. One further than the next skips ahead: the frame is stepped from a
//! fresh state, since the expectation was made for a frame that never came. No seq means the
//! next one.

/// What to do with a frame of an existing stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decision {
    /// The last seq and frame again: answer with the last frame's reply and step nothing.
    Replay,
    /// The last seq with another frame: refuse it.
    Reused { seq: u64 },
    /// Step the frame as `seq`; `gap`: from a fresh state, not the stream's expectation.
    Step { seq: u64, gap: bool },
    /// Refuse the frame: `seq` is older than the last (or, without a seq, none follows it).
    Stale { seq: u64 },
}

/// The decision for a frame asking for `requested` on a stream whose last seq is `last`;
/// `same_frame` says whether the frame is the last one again (asked only for the last seq).
pub fn decide(last: u64, requested: Option<u64>, same_frame: impl FnOnce() -> bool) -> Decision {
    let following = last.checked_add(1);
    match requested {
        Some(seq) if seq == last => match same_frame() {
            true => Decision::Replay,
            false => Decision::Reused { seq },
        },
        Some(seq) if seq < last => Decision::Stale { seq },
        Some(seq) => Decision::Step { seq, gap: Some(seq) != following },
        None => match following {
            Some(seq) => Decision::Step { seq, gap: false },
            None => Decision::Stale { seq: last },
        },
    }
}

/// The seq of a stream's first frame: the one asked for, else 0.
pub fn first(requested: Option<u64>) -> u64 {
    requested.unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::Decision::{Replay, Reused, Stale, Step};
    use super::*;

    const MAX: u64 = u64::MAX;

    /// The decision for the same frame again, and for another frame.
    fn check(input: (u64, Option<u64>), same: Decision, other: Decision) {
        let (last, requested) = input;
        assert_eq!(decide(last, requested, || true), same, "last {last}, requested {requested:?}, same frame");
        assert_eq!(decide(last, requested, || false), other, "last {last}, requested {requested:?}, another frame");
    }

    /// Only the last seq depends on the frame.
    fn check_any_frame(input: (u64, Option<u64>), expected: Decision) {
        check(input, expected, expected);
    }

    #[test]
    fn each_rule_at_its_edges() {
        for (input, expected) in [
            // No seq: the next one, without a gap.
            ((0, None), Step { seq: 1, gap: false }),
            ((5, None), Step { seq: 6, gap: false }),
            ((MAX - 1, None), Step { seq: MAX, gap: false }),
            // ... and none follows the largest.
            ((MAX, None), Stale { seq: MAX }),
            // The next seq.
            ((0, Some(1)), Step { seq: 1, gap: false }),
            ((5, Some(6)), Step { seq: 6, gap: false }),
            ((MAX - 1, Some(MAX)), Step { seq: MAX, gap: false }),
            // Beyond the next: a gap.
            ((0, Some(2)), Step { seq: 2, gap: true }),
            ((5, Some(7)), Step { seq: 7, gap: true }),
            ((5, Some(MAX)), Step { seq: MAX, gap: true }),
            ((0, Some(MAX)), Step { seq: MAX, gap: true }),
            // Older: refused.
            ((5, Some(4)), Stale { seq: 4 }),
            ((5, Some(0)), Stale { seq: 0 }),
            ((MAX, Some(0)), Stale { seq: 0 }),
            ((MAX, Some(MAX - 1)), Stale { seq: MAX - 1 }),
        ] {
            check_any_frame(input, expected);
        }
        // The last again: a retry with the same frame, refused with another.
        for last in [0, 5, MAX] {
            check((last, Some(last)), Replay, Reused { seq: last });
        }
    }

    #[test]
    fn the_frame_is_compared_only_for_the_last_seq() {
        for (last, requested) in [(5, None), (5, Some(4)), (5, Some(6)), (5, Some(9)), (MAX, None)] {
            decide(last, requested, || panic!("compared the frame for {requested:?} after {last}"));
        }
    }

    /// Every pair over small seqs and the top of the range, against the rules as stated.
    #[test]
    fn every_pair_near_zero_and_near_the_top_follows_the_rules() {
        let seqs: Vec<u64> = (0..12).chain(MAX - 11..=MAX).collect();
        for &last in &seqs {
            for requested in seqs.iter().copied().map(Some).chain([None]) {
                let other = match requested {
                    Some(r) if r == last => Reused { seq: r },
                    Some(r) if r < last => Stale { seq: r },
                    Some(r) => Step { seq: r, gap: r - last > 1 },
                    None if last == MAX => Stale { seq: MAX },
                    None => Step { seq: last + 1, gap: false },
                };
                let same = if requested == Some(last) { Replay } else { other };
                check((last, requested), same, other);
            }
        }
    }

    #[test]
    fn a_first_frame_takes_its_seq_or_zero() {
        assert_eq!(first(None), 0);
        assert_eq!(first(Some(0)), 0);
        assert_eq!(first(Some(17)), 17);
        assert_eq!(first(Some(MAX)), MAX);
    }
}
