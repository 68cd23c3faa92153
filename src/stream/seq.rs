//! The seq rules of a stream, as a pure function: what a frame with a requested seq does to a
//! stream whose last frame had seq `last`. The store applies the decision; nothing else decides.
//!
//! A seq must grow. The last seq again is a retry: the earlier reply, nothing stepped. An older
//! one is refused. One further than the next skips ahead: the frame is stepped from a fresh state,
//! since the expectation was made for a frame that never came. No seq means the next one.

/// What to do with a frame of an existing stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decision {
    /// The last seq again: answer with the last frame's reply and step nothing.
    Replay,
    /// Step the frame as `seq`; `gap`: from a fresh state, not the stream's expectation.
    Step { seq: u64, gap: bool },
    /// Refuse the frame: `seq` is older than the last (or, without a seq, none follows it).
    Stale { seq: u64 },
}

/// The decision for a frame asking for `requested` on a stream whose last seq is `last`.
pub fn decide(last: u64, requested: Option<u64>) -> Decision {
    let following = last.checked_add(1);
    match requested {
        Some(seq) if seq == last => Decision::Replay,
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
    use super::Decision::{Replay, Stale, Step};
    use super::*;

    const MAX: u64 = u64::MAX;

    fn check(input: (u64, Option<u64>), expected: Decision) {
        let (last, requested) = input;
        assert_eq!(decide(last, requested), expected, "last {last}, requested {requested:?}");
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
            // The last again: a retry.
            ((0, Some(0)), Replay),
            ((5, Some(5)), Replay),
            ((MAX, Some(MAX)), Replay),
            // Older: refused.
            ((5, Some(4)), Stale { seq: 4 }),
            ((5, Some(0)), Stale { seq: 0 }),
            ((MAX, Some(0)), Stale { seq: 0 }),
            ((MAX, Some(MAX - 1)), Stale { seq: MAX - 1 }),
        ] {
            check(input, expected);
        }
    }

    /// Every pair over small seqs and the top of the range, against the rules as stated.
    #[test]
    fn every_pair_near_zero_and_near_the_top_follows_the_rules() {
        let seqs: Vec<u64> = (0..12).chain(MAX - 11..=MAX).collect();
        for &last in &seqs {
            for requested in seqs.iter().copied().map(Some).chain([None]) {
                let expected = match requested {
                    Some(r) if r == last => Replay,
                    Some(r) if r < last => Stale { seq: r },
                    Some(r) => Step { seq: r, gap: r - last > 1 },
                    None if last == MAX => Stale { seq: MAX },
                    None => Step { seq: last + 1, gap: false },
                };
                check((last, requested), expected);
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
