//! JSON frame bodies: `{"model":..,"seq":..,"frame":[numbers]}`, the body of a POST and a
//! WebSocket text message.
//!
//! Decoding is on every frame's path, so [`read_plain`] reads the shape clients send (keys
//! without escapes, each once; numbers of ≤ 19 digits whose power of ten, fraction and exponent
//! together, is within 10^±22) and gives up on anything else, which then goes to serde_json: so
//! every body decodes to exactly what serde_json makes of it, errors included. Numbers are converted as serde_json
//! converts them (significand as f64, times or divided by the f64 power of ten, then f32), so the
//! fast path changes no bit of any frame (`tests` compare it with serde_json).

use serde::Deserialize;

/// A JSON frame: the body of a POST and a WebSocket text message.
#[derive(Debug, Deserialize)]
pub struct FrameRequest {
    pub model: Option<String>,
    pub seq: Option<u64>,
    #[serde(deserialize_with = "frame_values")]
    pub frame: Vec<f32>,
}

impl FrameRequest {
    /// A JSON body: read directly when it has the plain shape clients send, else by serde_json
    /// (the same result either way).
    pub fn from_json(body: &[u8]) -> Result<FrameRequest, serde_json::Error> {
        read_plain(body).map_or_else(|| serde_json::from_slice(body), Ok)
    }
}

/// Room for a lane frame (960 values) from the start: a JSON array does not say its length,
/// and growing from empty reallocated ten times per frame.
const FRAME_CAPACITY: usize = 1024;

fn frame_values<'de, D: serde::Deserializer<'de>>(deserializer: D) -> Result<Vec<f32>, D::Error> {
    struct Values;
    impl<'de> serde::de::Visitor<'de> for Values {
        type Value = Vec<f32>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("an array of numbers")
        }
        fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<Vec<f32>, A::Error> {
            let mut values = Vec::with_capacity(seq.size_hint().unwrap_or(FRAME_CAPACITY).min(FRAME_CAPACITY));
            while let Some(value) = seq.next_element()? {
                values.push(value);
            }
            Ok(values)
        }
    }
    deserializer.deserialize_seq(Values)
}

/// The request, or `None` where the body is not in the plain shape (serde_json decides then).
fn read_plain(body: &[u8]) -> Option<FrameRequest> {
    let mut c = Cursor { text: body, at: 0 };
    let (mut model, mut seq, mut frame) = (None, None, None);
    c.skip_space();
    c.expect(b'{')?;
    loop {
        c.skip_space();
        let key = c.plain_string()?;
        c.skip_space();
        c.expect(b':')?;
        c.skip_space();
        match key {
            b"model" if model.is_none() => model = Some(c.null_or(|c| Some(c.plain_str()?.to_owned()))?),
            b"seq" if seq.is_none() => seq = Some(c.null_or(Cursor::unsigned)?),
            b"frame" if frame.is_none() => frame = Some(c.numbers()?),
            _ => return None,
        }
        c.skip_space();
        match c.next()? {
            b',' => continue,
            b'}' => break,
            _ => return None,
        }
    }
    c.skip_space();
    (c.at == body.len()).then_some(())?;
    Some(FrameRequest { model: model.flatten(), seq: seq.flatten(), frame: frame? })
}

/// A significand of ≤ 19 digits as f64, as serde_json converts it: below 2^63 unless it has
/// all 19, and then the signed conversion is one instruction.
fn as_f64(significand: u64) -> f64 {
    i64::try_from(significand).map_or(significand as f64, |s| s as f64)
}

/// The f64 negated (without a branch: the sign is a coin toss in a frame), then narrowed.
fn narrowed(negative: bool, magnitude: f64) -> f32 {
    f64::from_bits(magnitude.to_bits() | u64::from(negative) << 63) as f32
}

struct Cursor<'a> {
    text: &'a [u8],
    at: usize,
}

/// serde_json's powers of ten for a number's fraction and exponent: the f64 literals 1e0..1e22.
const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19, 1e20, 1e21,
    1e22,
];

/// Digits a u64 significand always holds.
const MAX_DIGITS: usize = 19;

/// Integers below 10^15 < 2^53 convert to f32 the same through u64, i64 or f64.
const MAX_EXACT_INTEGER_DIGITS: usize = 15;

impl<'a> Cursor<'a> {
    fn peek(&self) -> Option<u8> {
        self.text.get(self.at).copied()
    }

    fn next(&mut self) -> Option<u8> {
        let byte = self.peek()?;
        self.at += 1;
        Some(byte)
    }

    fn expect(&mut self, byte: u8) -> Option<()> {
        (self.next()? == byte).then_some(())
    }

    fn skip_space(&mut self) {
        while matches!(self.peek(), Some(b' ' | b'\t' | b'\n' | b'\r')) {
            self.at += 1;
        }
    }

    /// `null` gives `Some(None)`; otherwise what `read` reads.
    fn null_or<T>(&mut self, read: impl FnOnce(&mut Self) -> Option<T>) -> Option<Option<T>> {
        if self.text[self.at..].starts_with(b"null") {
            self.at += 4;
            return Some(None);
        }
        read(self).map(Some)
    }

    /// A string's bytes, if it has no escapes and no control characters.
    fn plain_string(&mut self) -> Option<&'a [u8]> {
        self.expect(b'"')?;
        let start = self.at;
        let len = self.text[start..].iter().position(|&b| b == b'"' || b == b'\\' || b < 0x20)?;
        self.at += len;
        self.expect(b'"')?;
        let text: &'a [u8] = self.text;
        Some(&text[start..start + len])
    }

    fn plain_str(&mut self) -> Option<&'a str> {
        std::str::from_utf8(self.plain_string()?).ok()
    }

    /// Digits, without a leading zero unless alone; their value and count.
    fn digits(&mut self) -> Option<(u64, usize)> {
        let start = self.at;
        let (value, count) = self.digit_run(0);
        let leading_zero = count > 1 && self.text[start] == b'0';
        (count > 0 && count <= MAX_DIGITS && !leading_zero).then_some((value, count))
    }

    /// The digits from the cursor on, appended to `value` (wrapping past 19 digits, which the
    /// callers reject), and how many there were.
    fn digit_run(&mut self, mut value: u64) -> (u64, usize) {
        let start = self.at;
        while let Some(d) = self.peek().map(|b| b.wrapping_sub(b'0')).filter(|&d| d <= 9) {
            value = value.wrapping_mul(10).wrapping_add(u64::from(d));
            self.at += 1;
        }
        (value, self.at - start)
    }

    fn unsigned(&mut self) -> Option<u64> {
        let (value, _) = self.digits()?;
        (!matches!(self.peek(), Some(b'.' | b'e' | b'E'))).then_some(value)
    }

    /// One number as serde_json makes an f32 of it: a decimal through f64 (the significand
    /// divided by the power of ten, negated, narrowed), an exponent form likewise (see
    /// [`Cursor::scaled`]), an integer through u64 or i64, which for ≤ 15 digits is exact either way.
    fn number(&mut self) -> Option<f32> {
        let negative = self.peek() == Some(b'-');
        self.at += usize::from(negative);
        let (integer, integer_digits) = self.digits()?;
        let exponent_follows = |c: &Self| matches!(c.peek(), Some(b'e' | b'E'));
        if self.peek() == Some(b'.') {
            self.at += 1;
            let (significand, fraction_digits) = self.digit_run(integer);
            if fraction_digits == 0 || integer_digits + fraction_digits > MAX_DIGITS {
                return None;
            }
            if exponent_follows(self) {
                return self.scaled(negative, significand, -(fraction_digits as i64));
            }
            Some(narrowed(negative, as_f64(significand) / POW10[fraction_digits]))
        } else if exponent_follows(self) {
            self.scaled(negative, integer, 0)
        } else if integer_digits <= MAX_EXACT_INTEGER_DIGITS {
            Some(f32::from_bits((integer as f32).to_bits() | u32::from(negative) << 31))
        } else {
            None
        }
    }

    /// The rest of a number from its `e`: `significand · 10^(power + exponent)` as serde_json
    /// computes it (times or divided by the f64 power of ten). `None` when the exponent is
    /// malformed or the power beyond 10^±22. Out of line: most frames have no exponents, and
    /// the number loop stays small without it.
    #[inline(never)]
    fn scaled(&mut self, negative: bool, significand: u64, power: i64) -> Option<f32> {
        self.at += 1;
        let exponent_negative = self.peek() == Some(b'-');
        self.at += usize::from(matches!(self.peek(), Some(b'+' | b'-')));
        let (exponent, count) = self.digit_run(0);
        if count == 0 || count > 4 {
            return None;
        }
        let power = power + if exponent_negative { -(exponent as i64) } else { exponent as i64 };
        let scale = *POW10.get(usize::try_from(power.unsigned_abs()).ok()?)?;
        let significand = as_f64(significand);
        Some(narrowed(negative, if power >= 0 { significand * scale } else { significand / scale }))
    }

    /// `[n, n, ...]`.
    fn numbers(&mut self) -> Option<Vec<f32>> {
        self.expect(b'[')?;
        let mut values = Vec::with_capacity(FRAME_CAPACITY);
        self.skip_space();
        if self.peek() == Some(b']') {
            self.at += 1;
            return Some(values);
        }
        loop {
            values.push(self.number()?);
            self.skip_space();
            match self.next()? {
                b',' => self.skip_space(),
                b']' => return Some(values),
                _ => return None,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The fast path either gives up or agrees with serde_json to the bit.
    fn agrees(body: &str) -> Result<bool, TestCaseError> {
        let fast = read_plain(body.as_bytes());
        let slow = serde_json::from_str::<FrameRequest>(body);
        match (fast, slow) {
            (None, _) => Ok(false),
            (Some(f), Ok(s)) => {
                prop_assert_eq!(&f.model, &s.model, "{}", body);
                prop_assert_eq!(f.seq, s.seq, "{}", body);
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                prop_assert_eq!(bits(&f.frame), bits(&s.frame), "{}", body);
                Ok(true)
            }
            (Some(_), Err(e)) => Err(TestCaseError::fail(format!("fast path accepted {body:?}, serde_json: {e}"))),
        }
    }

    #[test]
    fn plain_bodies_take_the_fast_path_and_match_serde() {
        for body in [
            r#"{"model":"lane","frame":[0.5,-0.25,1,-0,0,12.0078125,-3]}"#,
            r#" { "frame" : [ 1.5 , 2 ] , "seq" : 7 , "model" : null } "#,
            r#"{"seq":null,"frame":[]}"#,
            "{\"frame\":[0.123456789012345678]}",
            "{\"frame\":[123456789012345678.9,0.00000000000000001,999999999999999]}",
            "{\"model\":\"l\u{e4}ne\",\"frame\":[-0.0]}",
            r#"{"frame":[1e-05,-2.5E+3,7e22,1e-22,3E0,-0e5,1.25e-7,12345678901234567e5]}"#,
        ] {
            assert!(agrees(body).is_ok_and(|fast| fast), "{body}");
        }
    }

    #[test]
    fn anything_else_is_left_to_serde() {
        for body in [
            r#"{"frame":[1e23]}"#,
            r#"{"frame":[1.5e-22]}"#,
            r#"{"frame":[1e]}"#,
            r#"{"frame":[1e+]}"#,
            r#"{"frame":[1e00001]}"#,
            r#"{"frame":[1.e5]}"#,
            r#"{"frame":[01]}"#,
            r#"{"frame":[1.]}"#,
            r#"{"frame":[.5]}"#,
            r#"{"frame":[-]}"#,
            r#"{"frame":[1,]}"#,
            r#"{"frame":[1 2]}"#,
            r#"{"frame":[1],"frame":[2]}"#,
            r#"{"frame":[1],"extra":1}"#,
            r#"{"model":"a\"b","frame":[1]}"#,
            r#"{"seq":1.0,"frame":[1]}"#,
            r#"{"seq":-1,"frame":[1]}"#,
            r#"{"model":"lane"}"#,
            r#"{"frame":[1]} x"#,
            r#"{"frame":[12345678901234567890]}"#,
            r#"{"frame":[0.1234567890123456789]}"#,
            r#"{"frame":[1234567890123456]}"#,
            r#"{"frame":[1]"#,
            "",
        ] {
            assert!(read_plain(body.as_bytes()).is_none(), "{body}");
        }
    }

    fn number_text() -> impl Strategy<Value = String> {
        prop_oneof![
            any::<f32>().prop_filter("finite", |v| v.is_finite()).prop_map(|v| v.to_string()),
            (-1.0f64..1.0).prop_map(|v| format!("{v:.4}")),
            (any::<i32>(), 0usize..24).prop_map(|(v, d)| format!(
                "{}{}",
                v,
                if d > 0 { format!(".{}", "7".repeat(d)) } else { String::new() }
            )),
            "-?(0|[1-9][0-9]{0,20})(\\.[0-9]{1,22})?([eE][+-]?[0-9]{1,2})?",
        ]
    }

    proptest! {
        #[test]
        fn generated_bodies_agree_with_serde(numbers in prop::collection::vec(number_text(), 0..40), seq in prop::option::of(any::<u64>()), spaced in any::<bool>()) {
            let sep = if spaced { " ,\n " } else { "," };
            let seq = seq.map_or(String::new(), |s| format!("\"seq\":{s},"));
            agrees(&format!("{{{seq}\"model\":\"lane\",\"frame\":[{}]}}", numbers.join(sep)))?;
        }

        #[test]
        fn plain_numbers_always_take_the_fast_path(numbers in prop::collection::vec("-?(0|[1-9][0-9]{0,8})(\\.[0-9]{1,9})?([eE][+-]?(0?[0-9]|1[0-2]))?", 0..40)) {
            let body = format!("{{\"frame\":[{}]}}", numbers.join(","));
            prop_assert!(agrees(&body)?, "{}", body);
        }

        #[test]
        fn mangled_bodies_never_disagree(cut in 0usize..60, byte in prop::sample::select(b"{}[],:\"-.0123456789eE \\nx".to_vec())) {
            let body = r#"{"model":"lane","seq":3,"frame":[0.5,-1.25,3]}"#;
            let mut mangled = body.as_bytes().to_vec();
            if cut < mangled.len() {
                mangled[cut] = byte;
            }
            if let Ok(text) = std::str::from_utf8(&mangled) {
                agrees(text)?;
            }
        }
    }
}
