//! f32 values as JSON text: the bulk of a full frame reply (a lane reply is ~1 950 numbers).
//!
//! Every value gets its shortest round-trip text, byte for byte what `ryu::raw::format32`
//! writes; not finite is `null`. Under load, ryu was 44% of the server's CPU. Model outputs and
//! difference maps are mostly written `0.ddd` or `d.ddd` (1.9e-6 ≤ |v| < 2^24, not an
//! integer): on CPUs with AVX-512 those take a batched path, [`LANES`] at a time, written so
//! that the compiler vectorises it (Schubfach's shortest digits, then eight digits at once in
//! one 64-bit word). Every other
//! value, and every CPU without AVX-512, goes through ryu. The batched path is checked against
//! ryu on every f32 it accepts (`every_fast_path_value_matches_ryu`, an ignored test).

/// Values per batch: enough independent work to hide the multiplies' latency.
const LANES: usize = 64;

/// Bytes one value may take in the reply buffer: a comma, a sign and two 8-byte words (ryu's
/// longest f32 text, `-1.1754944e-38`, is shorter).
const VALUE_ROOM: usize = 18;

/// `[v,v,...]`, or `null` for no array.
pub fn push_array(out: &mut Vec<u8>, values: Option<&[f32]>) {
    let Some(values) = values else {
        out.extend_from_slice(b"null");
        return;
    };
    out.push(b'[');
    if batched_text_pays() {
        let mut text = LaneText::default();
        let mut batch = [0f32; LANES];
        let mut comma = false;
        for chunk in values.chunks(LANES) {
            batch[..chunk.len()].copy_from_slice(chunk);
            lane_text(&batch, &mut text);
            out.reserve(VALUE_ROOM * chunk.len());
            for (i, &value) in chunk.iter().enumerate() {
                if comma {
                    out.push(b',');
                }
                comma = true;
                if text.len[i] == 0 {
                    push_f32(out, value);
                    continue;
                }
                let len = out.len();
                let negative = usize::from(value.is_sign_negative());
                // SAFETY: the chunk reserved VALUE_ROOM bytes per value and a value uses at
                // most that (comma, sign, two words), so `len + 17` is within capacity; the
                // words hold `text.len[i]` ≤ 16 ASCII bytes from the value's first byte on, so
                // the first `len + negative + text.len[i]` bytes are initialised.
                unsafe {
                    let at = out.as_mut_ptr().add(len);
                    at.write(b'-');
                    let digits = at.add(negative);
                    digits.cast::<u64>().write_unaligned(text.low[i].to_le());
                    digits.add(8).cast::<u64>().write_unaligned(text.high[i].to_le());
                    out.set_len(len + negative + text.len[i] as usize);
                }
            }
        }
    } else {
        push_each(out, values);
    }
    out.push(b']');
}

/// `v,v,...` through ryu, one value at a time: the path without AVX-512, and what the batched
/// path must equal.
fn push_each(out: &mut Vec<u8>, values: &[f32]) {
    for (i, &value) in values.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        push_f32(out, value);
    }
}

/// Longest text ryu writes for an f32 (`-1.2345678e-38` and the like).
const F32_TEXT_MAX: usize = 16;

/// One float's shortest round-trip text, written by ryu straight into `out`: through ryu's
/// own buffer, each number was written, read back and copied (a `memmove` call and a
/// store-forwarding stall per value). Not finite: `null`.
pub fn push_f32(out: &mut Vec<u8>, value: f32) {
    if !value.is_finite() {
        out.extend_from_slice(b"null");
        return;
    }
    out.reserve(F32_TEXT_MAX);
    let len = out.len();
    // SAFETY: `reserve` leaves at least F32_TEXT_MAX writable bytes after `len`; ryu's
    // `format32` writes at most that many, all ASCII, and returns the count, so the first
    // `len + written` bytes are initialised.
    unsafe {
        let written = ryu::raw::format32(value, out.as_mut_ptr().add(len));
        out.set_len(len + written);
    }
}

/// The batched path needs 64-bit vector lanes with multiplies and leading-zero counts; without
/// them the compiler would split it back into scalar code slower than ryu.
fn batched_text_pays() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512dq")
            && std::arch::is_x86_feature_detected!("avx512cd")
            && std::arch::is_x86_feature_detected!("avx512bw")
            && std::arch::is_x86_feature_detected!("avx512vl")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Per lane, the text of the value without its sign: bytes 0..8 in `low`, 8..16 in `high`
/// (little-endian), `len` bytes in all; `len` 0 where the value needs ryu.
struct LaneText {
    low: [u64; LANES],
    high: [u64; LANES],
    len: [u64; LANES],
}

impl Default for LaneText {
    fn default() -> Self {
        LaneText { low: [0; LANES], high: [0; LANES], len: [0; LANES] }
    }
}

/// Biased exponents of the values the batched path takes: 2^-19 ≤ |v| < 2^43; of those, it
/// writes `0.000ddd` and `dd.ddd`, and leaves integers (`120.0`) to ryu.
const FAST_EXPONENTS: std::ops::Range<u64> = 108..170;

/// Schubfach's decimal exponents over [`FAST_EXPONENTS`] (`k` = ⌊log10 2^q⌋, or of ¾·2^q at a
/// power of two), and `G[k - K_MIN]`: the top 63 bits of ⌊10^-k · 2^(125 - ⌊log2 10^-k⌋)⌋.
const K_MIN: i64 = -13;
static G: [u64; 19] = [
    0x48c2_7395_0000_0000,
    0x746a_5288_0000_0000,
    0x5d21_dba0_0000_0000,
    0x4a81_7c80_0000_0000,
    0x7735_9400_0000_0000,
    0x5f5e_1000_0000_0000,
    0x4c4b_4000_0000_0000,
    0x7a12_0000_0000_0000,
    0x61a8_0000_0000_0000,
    0x4e20_0000_0000_0000,
    0x7d00_0000_0000_0000,
    0x6400_0000_0000_0000,
    0x5000_0000_0000_0000,
    0x4000_0000_0000_0000,
    0x6666_6666_6666_6666,
    0x51eb_851e_b851_eb85,
    0x4189_374b_c6a7_ef9d,
    0x68db_8bac_710c_b295,
    0x53e2_d623_8da3_c211,
];

const LOW32: u64 = 0xffff_ffff;

/// x·y for x, y < 2^32, written so that it compiles to the 32×32→64 vector multiply.
#[inline(always)]
fn mul32(x: u64, y: u64) -> u64 {
    (x & LOW32) * (y & LOW32)
}

/// Shifts that give 0 from 64 on, as vector shifts do (Rust's would wrap the count).
#[inline(always)]
fn shr(x: u64, n: u64) -> u64 {
    if n >= 64 {
        0
    } else {
        x >> n
    }
}

#[inline(always)]
fn shl(x: u64, n: u64) -> u64 {
    if n >= 64 {
        0
    } else {
        x << n
    }
}

/// Schubfach's round-to-odd product for f32: the top 64 bits of g·cb·2^h, cut to 31 bits with
/// a sticky lowest bit. Built from 32×32→64 products (g split in halves, cb < 2^27), so that
/// it vectorises: the 64×64→128 form is scalar on x86.
#[inline(always)]
fn round_to_odd(g_high: u64, g_low: u64, cb: u64, h: u64) -> u64 {
    let upper = mul32(g_high, cb) + (mul32(g_low, cb) >> 32);
    let lower = mul32(g_low, cb) & LOW32;
    let s = 64 - h;
    let x = if s <= 32 { shl(upper, 32 - s) | shr(lower, s) } else { shr(upper, s - 32) };
    (x >> 31) | (((x & LOW32) + LOW32) >> 32)
}

/// Eight decimal digits of n < 10^8 as byte values 0..=9 in one word, the most significant in
/// the lowest byte (first in memory). Every product has 32-bit factors, so that it maps to one
/// short vector multiply (the 64-bit lane multiply takes three times as long).
#[inline(always)]
fn eight_digits(n: u64) -> u64 {
    let first4 = mul32(n, 3_518_437_209) >> 45; // n / 10_000
    let last4 = n - mul32(first4, 10_000);
    let [d0, d1, d2, d3] = four_digits(first4);
    let [d4, d5, d6, d7] = four_digits(last4);
    d0 | d1 << 8 | d2 << 16 | d3 << 24 | d4 << 32 | d5 << 40 | d6 << 48 | d7 << 56
}

/// The digits of n < 10^4, most significant first.
#[inline(always)]
fn four_digits(n: u64) -> [u64; 4] {
    let high = mul32(n, 10_486) >> 20; // n / 100
    let low = n - mul32(high, 100);
    let [d0, d1] = two_digits(high);
    let [d2, d3] = two_digits(low);
    [d0, d1, d2, d3]
}

/// The digits of n < 100.
#[inline(always)]
fn two_digits(n: u64) -> [u64; 2] {
    let tens = mul32(n, 103) >> 10; // n / 10
    [tens, n - ((tens << 3) + (tens << 1))]
}

/// The text of each value in `values` as ryu would write it, for the lanes the fast path
/// takes.
#[multiversion::multiversion(targets("x86_64+avx512f+avx512dq+avx512cd+avx512bw+avx512vl"))]
fn lane_text(values: &[f32; LANES], text: &mut LaneText) {
    for (i, &value) in values.iter().enumerate() {
        (text.low[i], text.high[i], text.len[i]) = value_text(value);
    }
}

/// One lane of [`lane_text`]: (bytes 0..8, bytes 8..16, length), length 0 if not taken.
/// Branch-free, so that the loop over lanes compiles to vector code.
#[inline(always)]
fn value_text(value: f32) -> (u64, u64, u64) {
    let bits = u64::from(value.to_bits());
    let biased = (bits >> 23) & 0xff;
    let in_range = FAST_EXPONENTS.contains(&biased);
    // Out-of-range lanes compute on a stand-in exponent and are discarded below.
    let q = if in_range { biased as i64 } else { 127 } - 150;
    let fraction = bits & ((1 << 23) - 1);
    let c = (1 << 23) | fraction;
    let regular = fraction != 0;
    // ⌊q·log10 2⌋ (or of ¾·2^q) and ⌊-k·log2 10⌋, by magic multipliers exact over this range.
    let k = if regular { (q * 78_913) >> 18 } else { (q * 78_913 - 32_753) >> 18 };
    let h = (q + ((-k * 1_741_647) >> 19) + 33) as u64;
    let g = G[((k - K_MIN) as usize).min(G.len() - 1)] + 1;
    let (g_high, g_low) = (g >> 32, g & LOW32);
    let odd = c & 1;
    let cb = c << 2;
    let cbl = if regular { cb - 2 } else { cb - 1 };
    let vb = round_to_odd(g_high, g_low, cb, h);
    let vbl = round_to_odd(g_high, g_low, cbl, h);
    let vbr = round_to_odd(g_high, g_low, cb + 2, h);
    // Shortest digits: one digit fewer if exactly one multiple of ten is inside the
    // rounding interval, else the nearer of s and s + 1 (ties to even).
    let s = vb >> 2;
    let s_tenths = mul32(s, 1_717_986_919) >> 34; // s / 10
    let sp10 = (s_tenths << 3) + (s_tenths << 1);
    let tp10 = sp10 + 10;
    let sp10_in = vbl + odd <= sp10 << 2;
    let tp10_in = (tp10 << 2) + odd <= vbr;
    let t = s + 1;
    let s_in = vbl + odd <= s << 2;
    let t_in = (t << 2) + odd <= vbr;
    let mid = (s + t) << 1;
    let nearer_s = (vb < mid) | ((vb == mid) & (s & 1 == 0));
    let pick_s = (s_in & !t_in) | ((s_in == t_in) & nearer_s);
    let one = if pick_s { s } else { t };
    let ten = if sp10_in { sp10 } else { tp10 };
    let f = if (s >= 100) & (sp10_in != tp10_in) { ten } else { one };
    // f < 1.7·10^8: a ninth digit, if any, is a 1.
    let ninth = f >= 100_000_000;
    let digits = eight_digits(if ninth { f - 100_000_000 } else { f });
    let trailing = u64::from(digits.leading_zeros()) / 8;
    let leading = if ninth { 0 } else { u64::from(digits.trailing_zeros()) / 8 };
    let length = if ninth { 9 - trailing } else { 8 - leading - trailing };
    // Where the decimal point goes: after `point` digits (0.(zeros)(digits) when point ≤ 0).
    let point = length as i64 + k + trailing as i64;
    let ascii = (digits + 0x3030_3030_3030_3030) & shr(u64::MAX, 8 * trailing);
    // The digits' text: bytes 0..8 and the ninth.
    let first8 = if ninth { u64::from(b'1') | ascii << 8 } else { shr(ascii, 8 * leading) };
    let last = if ninth { ascii >> 56 } else { 0 };
    let dot = u64::from(b'.');
    let (low, high, len) = if point <= 0 {
        // 0.001234: "0." and -point zeros (2..=7 bytes), then the digits.
        let lead = (2 - point) as u64;
        let prefix = u64::from_le_bytes(*b"0.000000") & shr(u64::MAX, 64 - 8 * lead);
        (prefix | shl(first8, 8 * lead), shr(first8, 64 - 8 * lead) | shl(last, 8 * lead), lead + length)
    } else {
        // 12.34: `point` (1..=8 when taken) digits, the dot, the rest (at most 8 bytes).
        let p = (point as u64).min(8);
        let head = first8 & shr(u64::MAX, 64 - 8 * p);
        let tail = shr(first8, 8 * p) | shl(last, 64 - 8 * p);
        let tail_at = 8 * (p + 1);
        let low = head | shl(dot, 8 * p) | shl(tail, tail_at);
        let high =
            shr(tail, 64u64.wrapping_sub(tail_at)) | shl(tail, tail_at.wrapping_sub(64)) | shl(dot, (8 * p).wrapping_sub(64));
        (low, high, length + 1)
    };
    // Exponent notation and integers ("1e-7", "120.0") are left to ryu.
    let taken = in_range & (-6 < point) & (point < length as i64);
    (low, high, if taken { len } else { 0 })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(values: &[f32]) -> Vec<u8> {
        let mut out = b"[".to_vec();
        push_each(&mut out, values);
        out.push(b']');
        out
    }

    fn assert_same(values: &[f32]) {
        let mut out = Vec::new();
        push_array(&mut out, Some(values));
        if out != reference(values) {
            for &v in values {
                let mut one = Vec::new();
                push_array(&mut one, Some(&[v]));
                assert_eq!(
                    String::from_utf8_lossy(&one),
                    String::from_utf8_lossy(&reference(&[v])),
                    "bits {:#010x}",
                    v.to_bits()
                );
            }
        }
    }

    /// Every value in `range` of bit patterns, `step` apart, both signs, in arrays of LANES·8.
    fn check_patterns(range: std::ops::Range<u32>, step: usize) {
        let patterns: Vec<u32> = range.step_by(step).collect();
        for chunk in patterns.chunks(LANES * 8) {
            let values: Vec<f32> = chunk.iter().flat_map(|&b| [f32::from_bits(b), -f32::from_bits(b)]).collect();
            assert_same(&values);
        }
    }

    #[test]
    fn arrays_of_any_length_and_special_values_match_ryu() {
        let special = [
            0.0,
            -0.0,
            1.0,
            -1.0,
            0.1,
            1e-7,
            2e-6,
            0.999_999_9,
            1e30,
            f32::MIN_POSITIVE,
            1e-45,
            f32::MAX,
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ];
        for len in [0, 1, 2, LANES - 1, LANES, LANES + 1, 3 * LANES + 5] {
            let values: Vec<f32> = (0..len).map(|i| special[i % special.len()] * if i % 3 == 0 { 0.37 } else { 1.0 }).collect();
            assert_same(&values);
        }
        let mut out = Vec::new();
        push_array(&mut out, None);
        assert_eq!(out, b"null");
    }

    #[test]
    fn values_near_every_binade_edge_match_ryu() {
        for biased in 100..180u32 {
            let base = biased << 23;
            check_patterns(base..base + 600, 1);
            check_patterns(base + (1 << 23) - 600..base + (1 << 23), 1);
        }
    }

    #[test]
    fn a_spread_of_all_positive_f32_matches_ryu() {
        check_patterns(0..0x7f80_0000, 4_099);
    }

    /// All of the batched path's range, both signs (~10^9 values; a minute or so with
    /// `cargo test --release -- --ignored every_fast_path_value`).
    #[test]
    #[ignore]
    fn every_fast_path_value_matches_ryu() {
        check_patterns((FAST_EXPONENTS.start as u32) << 23..(FAST_EXPONENTS.end as u32) << 23, 1);
    }
}
