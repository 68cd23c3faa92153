//! Who may ask what, before a handler runs: the Host and Origin checks, and `auth`'s token check
//! with the scope each route needs. Every route's scope is in one table ([`scope_of`]); a route
//! missing from it needs `admin`, so a new route stays closed until it is declared.
//!
//! - Host (DNS rebinding: a web page whose name resolves to this machine is same-origin to the
//!   browser): without tokens, only IP literals, `localhost`, `*.localhost` and `--allowed-hosts`
//!   are served. With tokens any Host is, unless `--allowed-hosts` lists some: a page cannot make
//!   the browser send a bearer token, so rebinding gains it nothing.
//! - Origin (cross-site requests and WebSocket hijacking): a request without one (curl, servers)
//!   or from the server's own origin passes; any other must be in `--allowed-origins`.
//! - Token: `Authorization: Bearer TOKEN`; a WebSocket upgrade may instead offer the subprotocol
//!   `bearer.TOKEN` (beside `expectd`, which the server selects) or `?access_token=TOKEN`, as a
//!   browser cannot set headers on one. None of them is ever logged.

use std::net::IpAddr;
use std::num::NonZeroU32;
use std::path::PathBuf;
use std::sync::{Arc, RwLock};

use axum::extract::{MatchedPath, RawPathParams, Request, State};
use axum::http::{header, HeaderMap, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use axum::RequestExt;
use governor::clock::{Clock, DefaultClock};
use governor::{DefaultKeyedRateLimiter, Quota};

use super::error::ApiError;
use crate::auth::{bearer, AuthError, Principal, Scope, TokenFileError, Tokens};

/// The WebSocket subprotocol the server selects; a token rides beside it as `bearer.TOKEN`.
pub const WS_PROTOCOL: &str = "expectd";
const WS_TOKEN_PREFIX: &str = "bearer.";
const WS_TOKEN_QUERY: &str = "access_token";
pub const WS_ROUTE: &str = "/v1/streams/{stream}/ws";

/// What a route needs; `None`: open to all (the probes).
pub fn scope_of(method: &Method, route: &str) -> Option<Scope> {
    let read = method == Method::GET || method == Method::HEAD;
    match route {
        "/healthz" | "/readyz" => None,
        "/metrics" => Some(Scope::Metrics),
        "/v1/models" | "/v1/streams" | "/v1/streams/{stream}/view.png" if read => Some(Scope::Read),
        "/v1/streams/{stream}" if read => Some(Scope::Read),
        "/v1/events" | "/v1/streams/{stream}/events" if read => Some(Scope::Read),
        // The page's files hold no data: it asks for the token, then the API checks it.
        "/" | "/assets/{file}" if read => None,
        "/v1/streams/{stream}/frames" if method == Method::POST => Some(Scope::Write),
        WS_ROUTE if read => Some(Scope::Write),
        // The Open Inference Protocol's: probes open, metadata `read`, inference `write`.
        "/v2/health/live" | "/v2/health/ready" if read => None,
        "/v2"
        | "/v2/models/{model}"
        | "/v2/models/{model}/versions/{version}"
        | "/v2/models/{model}/ready"
        | "/v2/models/{model}/versions/{version}/ready"
            if read =>
        {
            Some(Scope::Read)
        }
        "/v2/models/{model}/infer" | "/v2/models/{model}/versions/{version}/infer" if method == Method::POST => {
            Some(Scope::Write)
        }
        _ => Some(Scope::Admin),
    }
}

/// Who is limited together: a token, or without tokens one peer address.
#[derive(Clone, Debug, Hash, PartialEq, Eq)]
pub enum Client {
    Token(Principal),
    Peer(IpAddr),
}

pub struct Access {
    tokens: RwLock<Arc<Tokens>>,
    tokens_path: Option<PathBuf>,
    /// Lower case; `*` allows any.
    origins: Vec<String>,
    /// Lower case names, without ports.
    hosts: Vec<String>,
    limiter: Option<DefaultKeyedRateLimiter<Client>>,
}

impl Access {
    pub fn new(
        tokens_path: Option<PathBuf>,
        origins: &[String],
        hosts: &[String],
        frames_per_second: Option<NonZeroU32>,
    ) -> Result<Access, TokenFileError> {
        let tokens = tokens_path.as_deref().map(Tokens::load).transpose()?.unwrap_or_else(Tokens::open);
        let lower = |list: &[String]| {
            list.iter().map(|s| s.trim().trim_end_matches('/').to_ascii_lowercase()).filter(|s| !s.is_empty()).collect()
        };
        Ok(Access {
            tokens: RwLock::new(Arc::new(tokens)),
            tokens_path,
            origins: lower(origins),
            hosts: lower(hosts),
            limiter: frames_per_second.map(|n| DefaultKeyedRateLimiter::keyed(Quota::per_second(n))),
        })
    }

    pub fn tokens(&self) -> Arc<Tokens> {
        self.tokens.read().unwrap_or_else(std::sync::PoisonError::into_inner).clone()
    }

    /// Reads the token file again (SIGHUP); `Ok(false)` when there is none. A file that does
    /// not parse leaves the current tokens in force.
    pub fn reload_tokens(&self) -> Result<bool, TokenFileError> {
        let Some(path) = &self.tokens_path else { return Ok(false) };
        let tokens = Tokens::load(path)?;
        *self.tokens.write().unwrap_or_else(std::sync::PoisonError::into_inner) = Arc::new(tokens);
        Ok(true)
    }

    /// Takes one frame from the client's rate allowance (`--rate-limit`).
    pub fn admit_frame(&self, principal: &Principal, peer: Option<IpAddr>) -> Result<(), ApiError> {
        let Some(limiter) = &self.limiter else { return Ok(()) };
        let client = match peer {
            Some(ip) if principal.is_anonymous() => Client::Peer(ip),
            _ => Client::Token(principal.clone()),
        };
        limiter.check_key(&client).map_err(|not_until| {
            let wait = not_until.wait_time_from(DefaultClock::default().now());
            ApiError::RateLimited { seconds: wait.as_secs_f64().ceil().max(1.0) as u32 }
        })
    }

    /// Forgets the rate state of clients that are back to a full allowance.
    pub fn forget_idle_clients(&self) {
        if let Some(limiter) = &self.limiter {
            limiter.retain_recent();
            limiter.shrink_to_fit();
        }
    }

    fn check_host(&self, headers: &HeaderMap, tokens_required: bool) -> Result<(), ApiError> {
        let Some(host) = headers.get(header::HOST) else { return Ok(()) };
        let text = host.to_str().map_err(|_| ApiError::HostNotAllowed(String::from_utf8_lossy(host.as_bytes()).into()))?;
        let name = host_name(text).to_ascii_lowercase();
        let literal = name.trim_start_matches('[').trim_end_matches(']').parse::<IpAddr>().is_ok();
        let listed = self.hosts.contains(&name);
        let local = name == "localhost" || name.ends_with(".localhost");
        let ok = if self.hosts.is_empty() && tokens_required { true } else { literal || local || listed };
        if ok {
            Ok(())
        } else {
            Err(ApiError::HostNotAllowed(text.to_string()))
        }
    }

    fn check_origin(&self, headers: &HeaderMap) -> Result<(), ApiError> {
        let Some(origin) = headers.get(header::ORIGIN) else { return Ok(()) };
        let origin = String::from_utf8_lossy(origin.as_bytes()).to_ascii_lowercase();
        let authority = origin.split_once("://").map(|(_, rest)| rest);
        let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).map(str::to_ascii_lowercase);
        let same_origin = authority.is_some() && authority == host.as_deref();
        if same_origin || self.origins.iter().any(|o| o == "*" || *o == origin) {
            Ok(())
        } else {
            Err(ApiError::OriginNotAllowed(origin))
        }
    }
}

/// `name` of `name:port`, `[v6]` of `[v6]:port`.
fn host_name(host: &str) -> &str {
    if host.starts_with('[') {
        return host.split_inclusive(']').next().unwrap_or(host);
    }
    host.rsplit_once(':').map_or(host, |(name, _)| name)
}

/// The token a request presents, from wherever its route allows one.
fn presented(request: &Request, websocket: bool) -> Option<&[u8]> {
    if let Some(value) = request.headers().get(header::AUTHORIZATION) {
        return bearer(value.as_bytes());
    }
    if !websocket {
        return None;
    }
    let offered = request
        .headers()
        .get_all(header::SEC_WEBSOCKET_PROTOCOL)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .find_map(|p| p.trim().strip_prefix(WS_TOKEN_PREFIX).map(str::as_bytes));
    offered.or_else(|| {
        request.uri().query()?.split('&').find_map(|pair| {
            let (key, value) = pair.split_once('=')?;
            (key == WS_TOKEN_QUERY).then_some(value.as_bytes())
        })
    })
}

/// The route layer: Host, Origin, then the token against the route's scope and stream. The
/// principal goes into the request (for handlers) and the response (for the access log).
pub async fn admit(State(access): State<Arc<Access>>, mut request: Request, next: Next) -> Response {
    let matched = request.extensions().get::<MatchedPath>().cloned();
    let route = matched.as_ref().map_or("", |m| m.as_str());
    let tokens = access.tokens();
    let admitted = async {
        access.check_host(request.headers(), tokens.required())?;
        access.check_origin(request.headers())?;
        let Some(scope) = scope_of(request.method(), route) else { return Ok(None) };
        // The stream matters only to a token with a prefix; without tokens nothing is looked up.
        let stream = match tokens.required() {
            true => request
                .extract_parts::<RawPathParams>()
                .await
                .ok()
                .and_then(|params| params.iter().find(|(k, _)| *k == "stream").map(|(_, v)| v.to_string())),
            false => None,
        };
        match tokens.check(presented(&request, route == WS_ROUTE), scope, stream.as_deref()) {
            Ok(principal) => Ok(Some(principal)),
            Err(AuthError::Hidden) => Err(ApiError::StreamNotFound(stream.unwrap_or_default())),
            Err(e) => Err(ApiError::Auth(e)),
        }
    }
    .await;
    let (mut response, principal) = match admitted {
        Ok(principal) => {
            if let Some(p) = &principal {
                request.extensions_mut().insert(p.clone());
            }
            (next.run(request).await, principal)
        }
        Err(e) => (e.into_response(), None),
    };
    let extensions = response.extensions_mut();
    if let Some(p) = principal {
        extensions.insert(p);
    }
    if let Some(m) = matched {
        extensions.insert(m);
    }
    response
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn headers(pairs: &[(header::HeaderName, &str)]) -> HeaderMap {
        pairs.iter().map(|(k, v)| (k.clone(), HeaderValue::from_str(v).expect("header"))).collect()
    }

    fn access(origins: &[&str], hosts: &[&str]) -> Access {
        let list = |l: &[&str]| l.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        Access::new(None, &list(origins), &list(hosts), None).expect("access")
    }

    #[test]
    fn every_route_has_its_scope_and_unknown_ones_need_admin() {
        let (get, post, delete) = (Method::GET, Method::POST, Method::DELETE);
        assert_eq!(scope_of(&get, "/healthz"), None);
        assert_eq!(scope_of(&get, "/metrics"), Some(Scope::Metrics));
        assert_eq!(scope_of(&get, "/v1/streams/{stream}"), Some(Scope::Read));
        assert_eq!(scope_of(&delete, "/v1/streams/{stream}"), Some(Scope::Admin));
        assert_eq!(scope_of(&post, "/v1/streams/{stream}/frames"), Some(Scope::Write));
        assert_eq!(scope_of(&get, WS_ROUTE), Some(Scope::Write));
        assert_eq!(scope_of(&post, "/v1/something/new"), Some(Scope::Admin));
        assert_eq!(scope_of(&get, "/v2/health/ready"), None);
        assert_eq!(scope_of(&get, "/v2/models/{model}"), Some(Scope::Read));
        assert_eq!(scope_of(&post, "/v2/models/{model}/infer"), Some(Scope::Write));
        assert_eq!(scope_of(&get, "/v2/models/{model}/infer"), Some(Scope::Admin));
    }

    #[test]
    fn hosts_without_tokens_are_local_names_and_ip_literals() {
        let open = access(&[], &[]);
        for ok in ["127.0.0.1:8080", "[::1]:8080", "localhost:8080", "a.localhost", "10.0.0.7"] {
            assert!(open.check_host(&headers(&[(header::HOST, ok)]), false).is_ok(), "{ok}");
        }
        let evil = headers(&[(header::HOST, "evil.example:8080")]);
        assert!(matches!(open.check_host(&evil, false), Err(ApiError::HostNotAllowed(_))));
        assert!(open.check_host(&evil, true).is_ok(), "tokens: any host");
        let listed = access(&[], &["expectd.internal"]);
        assert!(listed.check_host(&headers(&[(header::HOST, "EXPECTD.internal:80")]), true).is_ok());
        assert!(listed.check_host(&evil, true).is_err(), "a list applies with tokens too");
    }

    #[test]
    fn origins_pass_when_absent_same_or_listed() {
        let a = access(&["https://ops.example"], &[]);
        assert!(a.check_origin(&headers(&[(header::HOST, "127.0.0.1:8080")])).is_ok());
        assert!(a.check_origin(&headers(&[(header::HOST, "127.0.0.1:8080"), (header::ORIGIN, "http://127.0.0.1:8080")])).is_ok());
        assert!(a.check_origin(&headers(&[(header::HOST, "x"), (header::ORIGIN, "https://OPS.example")])).is_ok());
        for bad in ["https://evil.example", "null", "http://127.0.0.1:8081"] {
            let h = headers(&[(header::HOST, "127.0.0.1:8080"), (header::ORIGIN, bad)]);
            assert!(matches!(a.check_origin(&h), Err(ApiError::OriginNotAllowed(_))), "{bad}");
        }
        assert!(access(&["*"], &[]).check_origin(&headers(&[(header::ORIGIN, "https://any")])).is_ok());
    }

    #[test]
    fn websocket_tokens_come_from_the_subprotocol_or_the_query() {
        let request = |uri: &str, pairs: &[(header::HeaderName, &str)]| {
            let mut r = Request::builder().uri(uri).body(axum::body::Body::empty()).expect("request");
            *r.headers_mut() = headers(pairs);
            r
        };
        let proto = request("/v1/streams/s/ws", &[(header::SEC_WEBSOCKET_PROTOCOL, "expectd, bearer.tok-123")]);
        assert_eq!(presented(&proto, true), Some(&b"tok-123"[..]));
        assert_eq!(presented(&proto, false), None, "only on the WebSocket route");
        let query = request("/v1/streams/s/ws?model=cross&access_token=tok-456", &[]);
        assert_eq!(presented(&query, true), Some(&b"tok-456"[..]));
        let header = request("/x?access_token=no", &[(header::AUTHORIZATION, "Bearer tok-789")]);
        assert_eq!(presented(&header, true), Some(&b"tok-789"[..]));
    }
}
