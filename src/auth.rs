//! Who may do what: the token table of `--auth-tokens` and the one check every transport asks
//! (HTTP routes and WebSocket upgrades today; any later transport the same way). Knows nothing
//! of HTTP: a transport finds the token a client presented and calls [`Tokens::check`] with the
//! scope its operation needs and the stream it touches.
//!
//! A token file has one token per line, `TOKEN SCOPES [PREFIX]`: scopes comma-separated from
//! `read`, `write`, `admin` and `metrics`; a token with a prefix sees only streams whose names
//! start with it. `#` starts a comment. Tokens are compared in constant time (every entry, padded
//! to one width, so neither which entry matched nor how long it is shows in the timing) and are
//! never part of an error or a [`Principal`]'s name, so they cannot reach a log.

use std::fmt;
use std::path::Path;
use std::sync::Arc;

use subtle::ConstantTimeEq;

use crate::stream::StreamId;

/// Shortest token accepted: 16 characters (`openssl rand -hex 32` makes 64).
pub const MIN_TOKEN_LEN: usize = 16;
/// Longest token accepted, and the width every comparison pads to.
pub const MAX_TOKEN_LEN: usize = 256;

/// What an operation needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Scope {
    /// Reading streams and models: the GET routes and watching.
    Read,
    /// Posting frames.
    Write,
    /// Deleting streams and anything else that changes the server.
    Admin,
    /// Reading `/metrics`.
    Metrics,
}

impl Scope {
    const ALL: [Scope; 4] = [Scope::Read, Scope::Write, Scope::Admin, Scope::Metrics];

    pub fn name(self) -> &'static str {
        match self {
            Scope::Read => "read",
            Scope::Write => "write",
            Scope::Admin => "admin",
            Scope::Metrics => "metrics",
        }
    }

    fn bit(self) -> u8 {
        1 << self as u8
    }
}

impl fmt::Display for Scope {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Who is asking: a token of the file (named by its file and line, never by the token) or,
/// without a token file, `anonymous` with every scope. Cheap to clone.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Principal(Arc<PrincipalInner>);

#[derive(Debug, PartialEq, Eq, Hash)]
struct PrincipalInner {
    name: String,
    scopes: u8,
    prefix: Option<String>,
}

impl Principal {
    fn anonymous() -> Principal {
        let scopes = Scope::ALL.iter().fold(0, |acc, s| acc | s.bit());
        Principal(Arc::new(PrincipalInner { name: "anonymous".into(), scopes, prefix: None }))
    }

    /// For logs and per-client limits: `FILE:LINE` of the token, or `anonymous`.
    pub fn name(&self) -> &str {
        &self.0.name
    }

    /// No token file: nobody is told apart.
    pub fn is_anonymous(&self) -> bool {
        self.0.name == "anonymous"
    }

    pub fn allows(&self, scope: Scope) -> bool {
        self.0.scopes & scope.bit() != 0
    }

    /// The streams this principal sees: names starting with the prefix (all without one).
    pub fn prefix(&self) -> Option<&str> {
        self.0.prefix.as_deref()
    }

    pub fn sees(&self, stream: &str) -> bool {
        self.prefix().is_none_or(|p| stream.starts_with(p))
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum AuthError {
    #[error("this server needs a bearer token (Authorization: Bearer TOKEN)")]
    Missing,
    #[error("the token is not valid")]
    Invalid,
    #[error("this token lacks the {0} scope")]
    Forbidden(Scope),
    /// The stream is outside the token's prefix: answered as if it did not exist, so names of
    /// other tenants' streams do not leak.
    #[error("no such stream")]
    Hidden,
}

#[derive(Debug, thiserror::Error)]
pub enum TokenFileError {
    #[error("cannot read the token file {path}: {source}")]
    Read { path: String, source: std::io::Error },
    #[error("{file}:{line}: {message}")]
    Line { file: String, line: usize, message: String },
    #[error("{0}: no tokens (an empty file would lock every client out)")]
    Empty(String),
}

struct Entry {
    /// The token, zero-padded to [`MAX_TOKEN_LEN`].
    padded: Box<[u8; MAX_TOKEN_LEN]>,
    len: u16,
    principal: Principal,
}

/// The token table; without a file, everyone is [`Principal`] `anonymous` with every scope.
pub struct Tokens {
    /// `None`: no token file.
    entries: Option<Vec<Entry>>,
    anonymous: Principal,
}

impl fmt::Debug for Tokens {
    // Never the tokens themselves.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.entries {
            None => f.write_str("Tokens(open)"),
            Some(entries) => write!(f, "Tokens({} entries)", entries.len()),
        }
    }
}

impl Tokens {
    /// No token file: every request is `anonymous`, with every scope.
    pub fn open() -> Tokens {
        Tokens { entries: None, anonymous: Principal::anonymous() }
    }

    pub fn load(path: &Path) -> Result<Tokens, TokenFileError> {
        let text =
            std::fs::read_to_string(path).map_err(|source| TokenFileError::Read { path: path.display().to_string(), source })?;
        let source = path.file_name().map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
        Tokens::parse(&text, &source)
    }

    /// The text of a token file; `source` names it in errors and in principals' names.
    pub fn parse(text: &str, source: &str) -> Result<Tokens, TokenFileError> {
        let mut entries: Vec<Entry> = Vec::new();
        for (index, raw) in text.lines().enumerate() {
            let line = index + 1;
            let bad = |message: String| TokenFileError::Line { file: source.to_string(), line, message };
            let content = raw.split_once('#').map_or(raw, |(before, _)| before);
            let fields: Vec<&str> = content.split_whitespace().collect();
            let (token, scopes, prefix) = match fields[..] {
                [] => continue,
                [token, scopes] => (token, scopes, None),
                [token, scopes, prefix] => (token, scopes, Some(prefix)),
                _ => return Err(bad("expected TOKEN SCOPES [PREFIX]".into())),
            };
            if !(MIN_TOKEN_LEN..=MAX_TOKEN_LEN).contains(&token.len()) {
                return Err(bad(format!("a token is {MIN_TOKEN_LEN} to {MAX_TOKEN_LEN} characters")));
            }
            // Characters that fit a bearer token, a WebSocket subprotocol and a query string
            // alike, with nothing to escape.
            if !token.bytes().all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'.' | b'_' | b'~')) {
                return Err(bad("a token is made of A-Z a-z 0-9 - . _ ~".into()));
            }
            let mut bits = 0u8;
            for name in scopes.split(',') {
                let scope = Scope::ALL
                    .into_iter()
                    .find(|s| s.name() == name)
                    .ok_or_else(|| bad(format!("unknown scope {name:?} (read, write, admin, metrics)")))?;
                bits |= scope.bit();
            }
            if let Some(p) = prefix {
                StreamId::parse(p).map_err(|e| bad(format!("prefix {p:?}: {e}")))?;
            }
            let mut padded = Box::new([0u8; MAX_TOKEN_LEN]);
            padded[..token.len()].copy_from_slice(token.as_bytes());
            if entries.iter().any(|e| e.padded == padded) {
                return Err(bad("this token is already listed".into()));
            }
            let principal = Principal(Arc::new(PrincipalInner {
                name: format!("{source}:{line}"),
                scopes: bits,
                prefix: prefix.map(str::to_string),
            }));
            entries.push(Entry { padded, len: token.len() as u16, principal });
        }
        if entries.is_empty() {
            return Err(TokenFileError::Empty(source.to_string()));
        }
        Ok(Tokens { entries: Some(entries), anonymous: Principal::anonymous() })
    }

    /// Whether requests need a token.
    pub fn required(&self) -> bool {
        self.entries.is_some()
    }

    /// Who presented `token` (`None`: no token given).
    pub fn authenticate(&self, token: Option<&[u8]>) -> Result<Principal, AuthError> {
        let Some(entries) = &self.entries else { return Ok(self.anonymous.clone()) };
        let token = token.ok_or(AuthError::Missing)?;
        if token.is_empty() {
            return Err(AuthError::Missing);
        }
        // The length of an over-long token is not a secret worth hiding.
        if token.len() > MAX_TOKEN_LEN {
            return Err(AuthError::Invalid);
        }
        let mut padded = [0u8; MAX_TOKEN_LEN];
        padded[..token.len()].copy_from_slice(token);
        let len = token.len() as u16;
        // Every entry is compared, whichever matches; at most one can (duplicates are refused).
        let mut found = None;
        for entry in entries {
            let same = entry.padded.as_slice().ct_eq(&padded) & entry.len.ct_eq(&len);
            if bool::from(same) {
                found = Some(&entry.principal);
            }
        }
        found.cloned().ok_or(AuthError::Invalid)
    }

    /// The one check: `token` is known, has `scope`, and (for an operation on one stream) sees
    /// `stream`. A missing scope is told before a hidden stream, so a 403 says nothing of names.
    pub fn check(&self, token: Option<&[u8]>, scope: Scope, stream: Option<&str>) -> Result<Principal, AuthError> {
        let principal = self.authenticate(token)?;
        if !principal.allows(scope) {
            return Err(AuthError::Forbidden(scope));
        }
        if stream.is_some_and(|s| !principal.sees(s)) {
            return Err(AuthError::Hidden);
        }
        Ok(principal)
    }
}

/// The token of an `Authorization: Bearer TOKEN` value (the scheme in any case).
pub fn bearer(authorization: &[u8]) -> Option<&[u8]> {
    let scheme = b"bearer ";
    if authorization.len() <= scheme.len() || !authorization[..scheme.len()].eq_ignore_ascii_case(scheme) {
        return None;
    }
    let token = authorization[scheme.len()..].trim_ascii();
    (!token.is_empty()).then_some(token)
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = "# operators\n\
        0123456789abcdef-admin   read,write,admin,metrics\n\
        plantA-writer-000000001  write,read  plantA.   # a plant's camera\n\
        \n\
        scraper-token-0000000001 metrics\n";

    fn tokens() -> Tokens {
        Tokens::parse(FILE, "tokens.txt").expect("valid file")
    }

    #[test]
    fn scopes_and_prefixes_come_from_the_file() {
        let t = tokens();
        let admin = t.check(Some(b"0123456789abcdef-admin"), Scope::Admin, Some("anything")).expect("admin");
        assert_eq!((admin.name(), admin.prefix()), ("tokens.txt:2", None));
        let plant = t.check(Some(b"plantA-writer-000000001"), Scope::Write, Some("plantA.cam1")).expect("writer");
        assert_eq!((plant.name(), plant.prefix()), ("tokens.txt:3", Some("plantA.")));
        assert_eq!(t.check(Some(b"plantA-writer-000000001"), Scope::Write, Some("plantB.cam1")), Err(AuthError::Hidden));
        assert_eq!(
            t.check(Some(b"plantA-writer-000000001"), Scope::Admin, Some("plantB.cam1")),
            Err(AuthError::Forbidden(Scope::Admin))
        );
        assert_eq!(t.check(Some(b"scraper-token-0000000001"), Scope::Read, None), Err(AuthError::Forbidden(Scope::Read)));
        assert!(t.check(Some(b"scraper-token-0000000001"), Scope::Metrics, None).is_ok());
    }

    #[test]
    fn unknown_missing_and_near_miss_tokens_are_refused() {
        let t = tokens();
        assert_eq!(t.check(None, Scope::Read, None), Err(AuthError::Missing));
        assert_eq!(t.check(Some(b""), Scope::Read, None), Err(AuthError::Missing));
        for wrong in [&b"0123456789abcdef-admiN"[..], b"0123456789abcdef-admin ", b"0123456789abcdef-admi", b"plantA"] {
            assert_eq!(t.check(Some(wrong), Scope::Read, None), Err(AuthError::Invalid), "{wrong:?}");
        }
        assert_eq!(t.check(Some(&[b'a'; 300]), Scope::Read, None), Err(AuthError::Invalid));
        assert!(t.required());
    }

    #[test]
    fn without_a_file_everyone_may_do_everything() {
        let t = Tokens::open();
        assert!(!t.required());
        for scope in Scope::ALL {
            let p = t.check(None, scope, Some("any")).expect("open");
            assert!(p.is_anonymous() && p.allows(scope));
        }
    }

    #[test]
    fn bad_lines_are_named_and_never_echo_the_token() {
        let check = |text: &str, line: usize, says: &str| {
            let err = Tokens::parse(text, "t").err().map(|e| e.to_string()).unwrap_or_default();
            assert!(err.starts_with(&format!("t:{line}: ")) && err.contains(says), "{text:?} -> {err}");
            assert!(!err.contains("secret"), "{err}");
        };
        check("short-secret read", 1, "16 to 256");
        check("# c\nsecret-but-long-enough read,delete", 2, "unknown scope \"delete\"");
        check("secret-but-long-enough read a b", 1, "TOKEN SCOPES");
        check("secret-but-long-enough", 1, "TOKEN SCOPES");
        check("secret-but-long-enough read bad/prefix", 1, "prefix");
        check("secret:but:long:enough read", 1, "made of");
        check("secret-but-long-enough read\nsecret-but-long-enough write", 2, "already listed");
        assert!(matches!(Tokens::parse("# nothing\n\n", "t"), Err(TokenFileError::Empty(_))));
        assert_eq!(format!("{:?}", tokens()), "Tokens(3 entries)");
    }

    #[test]
    fn bearer_headers_are_read_in_any_case() {
        assert_eq!(bearer(b"Bearer abc"), Some(&b"abc"[..]));
        assert_eq!(bearer(b"bearer  abc "), Some(&b"abc"[..]));
        assert_eq!(bearer(b"Basic abc"), None);
        assert_eq!(bearer(b"Bearer "), None);
        assert_eq!(bearer(b"Bearerabc"), None);
    }
}
