//! The network-facing limits of a real `expectd serve` process, on real sockets (issue 19):
//! timeouts and connection caps, tokens and tenants, Host and Origin, TLS and its reload, the
//! admin listener, load shedding and rate limits, the access log, and the WebSocket and URI
//! limits. Timeouts are set short by their flags so each test takes seconds.

use std::io::Write;
use std::net::TcpStream;
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::common::process::{in_shell, refusal, serve_command, ServerProcess};
use crate::raw::*;
use tokio_tungstenite::tungstenite::{self, client::IntoClientRequest, http::HeaderValue, Message};

const ADMIN: &str = "admin-token-0123456789abcdef";
const PLANT_A: &str = "plantA-token-0123456789abc";
const READER: &str = "reader-token-0123456789abc";

fn token_file(dir: &tempfile::TempDir) -> String {
    let path = dir.path().join("tokens.txt");
    let text = format!(
        "# who may do what\n{ADMIN} read,write,admin,metrics\n{PLANT_A} read,write plantA.   # one plant's cameras\n{READER} read\n"
    );
    std::fs::write(&path, text).expect("token file");
    path.display().to_string()
}

fn bearer(token: &str) -> String {
    format!("Bearer {token}")
}

type Socket = tungstenite::WebSocket<TcpStream>;

/// A WebSocket to `path` with extra upgrade headers; the HTTP reply when the upgrade is refused.
fn websocket(addr: std::net::SocketAddr, path: &str, headers: &[(&str, &str)]) -> Result<Socket, Reply> {
    let mut request = format!("ws://{addr}{path}").into_client_request().expect("request");
    for (k, v) in headers {
        let name = tungstenite::http::HeaderName::from_bytes(k.as_bytes()).expect("name");
        request.headers_mut().insert(name, HeaderValue::from_str(v).expect("header"));
    }
    let stream = TcpStream::connect(addr).expect("connect");
    stream.set_read_timeout(Some(Duration::from_secs(30))).expect("timeout");
    match tungstenite::client(request, stream) {
        Ok((socket, _)) => Ok(socket),
        Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(response))) => Err(Reply {
            status: response.status().as_u16(),
            headers: response
                .headers()
                .iter()
                .map(|(k, v)| (k.as_str().to_string(), v.to_str().unwrap_or("").to_string()))
                .collect(),
            body: response.body().clone().unwrap_or_default(),
        }),
        Err(e) => panic!("websocket to {path}: {e}"),
    }
}

fn next_text(socket: &mut Socket) -> serde_json::Value {
    loop {
        match socket.read().expect("read") {
            Message::Text(text) => return serde_json::from_str(&text).expect("JSON"),
            Message::Ping(_) | Message::Pong(_) => continue,
            other => panic!("expected text, got {other:?}"),
        }
    }
}

#[test]
fn slow_headers_and_idle_connections_are_cut_off() {
    let server = ServerProcess::start_blocking(&["--header-timeout", "1", "--idle-timeout", "1"]);
    // Slowloris: 20 connections sending their headers a byte at a time.
    let mut slow: Vec<(TcpStream, Option<Instant>)> = (0..20)
        .map(|_| {
            let mut s = TcpStream::connect(server.addr).expect("connect");
            s.write_all(b"GET /healthz HTTP/1.1\r\nx-slow: ").expect("send");
            (s, None)
        })
        .collect();
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(6) && slow.iter().any(|(_, closed)| closed.is_none()) {
        for (s, closed) in slow.iter_mut().filter(|(_, c)| c.is_none()) {
            if s.write_all(b"a").is_err() || closed_by_server(s, Duration::from_millis(10)) {
                *closed = Some(Instant::now());
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let latest = slow.iter().map(|(_, c)| c.map(|t| t - started)).collect::<Option<Vec<_>>>();
    let latest = latest.expect("every slow connection closed").into_iter().max().unwrap_or_default();
    assert!(latest < Duration::from_secs(4), "the last slow connection lasted {latest:?}");

    // A connection that sends nothing, and a keep-alive one idle after its reply.
    let mut silent = TcpStream::connect(server.addr).expect("connect");
    let mut kept = TcpStream::connect(server.addr).expect("connect");
    kept.write_all(format!("GET /healthz HTTP/1.1\r\nhost: {}\r\n\r\n", server.addr).as_bytes()).expect("send");
    assert_eq!(read_reply(&mut kept).expect("reply").status, 200);
    assert!(closed_by_server(&mut silent, Duration::from_secs(4)), "a silent connection outlived the header timeout");
    assert!(closed_by_server(&mut kept, Duration::from_secs(4)), "an idle keep-alive connection outlived the idle timeout");

    let m = metrics(server.addr, &[]);
    assert!(m["expectd_connections_closed_total{listener=\"data\",reason=\"header_timeout\"}"] >= 21.0, "{m:?}");
    assert!(m["expectd_connections_closed_total{listener=\"data\",reason=\"idle_timeout\"}"] >= 1.0, "{m:?}");
}

#[test]
fn a_stalled_body_gets_408_at_the_body_timeout() {
    let server = ServerProcess::start_blocking(&["--body-timeout", "1"]);
    let stalled: Vec<TcpStream> = (0..50)
        .map(|_| {
            let mut s = TcpStream::connect(server.addr).expect("connect");
            let head = format!(
                "POST /v1/streams/s/frames HTTP/1.1\r\nhost: {}\r\ncontent-type: application/json\r\ncontent-length: 1000000\r\n\r\n",
                server.addr
            );
            s.write_all(head.as_bytes()).expect("head");
            s.write_all(&vec![b' '; 500_000]).expect("half a body");
            s
        })
        .collect();
    for mut s in stalled {
        s.set_read_timeout(Some(Duration::from_secs(10))).expect("timeout");
        let reply = read_reply(&mut s).expect("a reply to the stalled body");
        assert_eq!((reply.status, reply.code().as_str()), (408, "body_timeout"), "{reply:?}");
    }
    assert_eq!(post_frame(server.addr, "s", &[], 0).status, 200, "the server still serves");
}

#[test]
fn past_max_connections_a_new_connection_gets_503_and_the_admin_port_still_answers() {
    let server = ServerProcess::start_blocking(&["--max-connections", "3", "--admin-addr", "127.0.0.1:0"]);
    let admin = server.admin.expect("admin address");
    let held: Vec<TcpStream> = (0..3).map(|_| TcpStream::connect(server.addr).expect("connect")).collect();
    std::thread::sleep(Duration::from_millis(200));
    let refused = get(server.addr, "/healthz", &[]);
    assert_eq!((refused.status, refused.code().as_str()), (503, "too_many_connections"), "{refused:?}");
    assert_eq!(refused.header("retry-after"), Some("1"));
    assert_eq!(get(admin, "/healthz", &[]).status, 200);
    assert_eq!(get(admin, "/readyz", &[]).status, 200);
    let m = metrics(admin, &[]);
    assert_eq!(m.get("expectd_connections{listener=\"data\"}"), Some(&3.0), "{m:?}");
    assert!(m["expectd_connections_refused_total{listener=\"data\"}"] >= 1.0);
    assert_eq!(get(admin, "/v1/models", &[]).status, 404, "the admin port serves only health and metrics");
    drop(held);
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(get(server.addr, "/healthz", &[]).status, 200);
}

#[test]
fn at_a_low_open_files_limit_websocket_clients_cannot_starve_the_probes() {
    // The finding: at `ulimit -n 256`, 400 WebSocket clients made /healthz time out.
    let command = in_shell(Some("ulimit -n 256"), &["--admin-addr", "127.0.0.1:0"]);
    let server = ServerProcess::spawn(command).expect("started");
    let admin = server.admin.expect("admin address");
    let mut open = Vec::new();
    let mut refused = 0;
    for i in 0..400 {
        match websocket(server.addr, &format!("/v1/streams/s{i}/ws?model=cross"), &[]) {
            Ok(socket) => open.push(socket),
            Err(reply) => {
                assert_eq!((reply.status, reply.code().as_str()), (503, "too_many_connections"), "{reply:?}");
                refused += 1;
            }
        }
    }
    assert!(refused > 0 && open.len() < 256, "{} open, {refused} refused", open.len());
    let started = Instant::now();
    assert_eq!(get(admin, "/healthz", &[]).status, 200);
    assert!(started.elapsed() < Duration::from_secs(2), "the liveness probe took {:?}", started.elapsed());
    // The open sockets still work.
    open[0].send(Message::binary(vec![0u8; 400])).expect("send");
    assert_eq!(next_text(&mut open[0])["seq"], 0);
}

#[test]
fn tokens_scopes_and_prefixes_decide_who_sees_and_touches_what() {
    let dir = tempfile::tempdir().expect("temp dir");
    let tokens = token_file(&dir);
    let server = ServerProcess::start_blocking(&["--auth-tokens", &tokens]);
    let (admin, plant, reader) = (bearer(ADMIN), bearer(PLANT_A), bearer(READER));
    let (admin, plant, reader) =
        ([("authorization", admin.as_str())], [("authorization", plant.as_str())], [("authorization", reader.as_str())]);

    // No token, a wrong one: 401 with the usual JSON error; the probes stay open.
    let none = post_frame(server.addr, "plantA.cam", &[], 0);
    assert_eq!((none.status, none.code().as_str(), none.header("www-authenticate")), (401, "unauthorized", Some("Bearer")));
    let wrong = get(server.addr, "/v1/streams", &[("authorization", "Bearer not-a-token-but-long-enough")]);
    assert_eq!((wrong.status, wrong.code().as_str()), (401, "unauthorized"));
    assert!(wrong.header("www-authenticate").is_some_and(|v| v.contains("invalid_token")));
    assert_eq!(get(server.addr, "/healthz", &[]).status, 200);
    assert_eq!(get(server.addr, "/readyz", &[]).status, 200);

    // Scopes: the reader may not post, nor read metrics; the plant token may not delete.
    assert_eq!(post_frame(server.addr, "plantA.cam", &admin, 0).status, 200);
    assert_eq!(post_frame(server.addr, "plantB.cam", &admin, 0).status, 200);
    let forbidden = post_frame(server.addr, "plantA.cam", &reader, 1);
    assert_eq!((forbidden.status, forbidden.code().as_str()), (403, "forbidden"));
    assert_eq!(get(server.addr, "/metrics", &reader).status, 403);
    assert_eq!(get(server.addr, "/metrics", &admin).status, 200);
    assert_eq!(post_frame(server.addr, "plantA.cam", &plant, 1).status, 200);

    // Prefix: the plant token sees only plantA.*; another plant's stream is "not found", with
    // the same reply as a stream that does not exist.
    let list = get(server.addr, "/v1/streams", &plant).json();
    let names: Vec<&str> = list["streams"].as_array().expect("streams").iter().filter_map(|s| s["stream"].as_str()).collect();
    assert_eq!(names, ["plantA.cam"]);
    let all = get(server.addr, "/v1/streams", &reader).json();
    assert_eq!(all["streams"].as_array().map(Vec::len), Some(2));
    for path in ["/v1/streams/plantB.cam", "/v1/streams/plantB.cam/view.png?layer=input"] {
        let hidden = get(server.addr, path, &plant);
        assert_eq!((hidden.status, hidden.code().as_str()), (404, "stream_not_found"), "{path}");
        assert_eq!(hidden.json()["error"]["message"], "no stream \"plantB.cam\"");
    }
    let missing = get(server.addr, "/v1/streams/plantA.nope", &plant);
    assert_eq!((missing.status, missing.code().as_str()), (404, "stream_not_found"));
    assert_eq!(post_frame(server.addr, "plantB.cam", &plant, 2).status, 404);
    assert_eq!(get(server.addr, "/v1/streams/plantA.cam/view.png?layer=input", &plant).status, 200);
    assert_eq!(request(server.addr, "DELETE", "/v1/streams/plantA.cam", &plant, b"").status, 403);
    assert_eq!(request(server.addr, "DELETE", "/v1/streams/plantB.cam", &admin, b"").status, 204);

    // WebSockets: a token as a subprotocol beside `expectd`, or in the query; none is a 401.
    let refused = websocket(server.addr, "/v1/streams/plantA.ws/ws?model=cross", &[]).expect_err("refused");
    assert_eq!((refused.status, refused.code().as_str()), (401, "unauthorized"));
    let protocol = format!("expectd, bearer.{PLANT_A}");
    let mut socket = websocket(server.addr, "/v1/streams/plantA.ws/ws?model=cross", &[("sec-websocket-protocol", &protocol)])
        .expect("upgraded");
    socket.send(Message::binary(vec![0u8; 400])).expect("send");
    assert_eq!(next_text(&mut socket)["stream"], "plantA.ws");
    let mut by_query =
        websocket(server.addr, &format!("/v1/streams/plantA.ws/ws?access_token={PLANT_A}"), &[]).expect("upgraded");
    by_query.send(Message::binary(vec![0u8; 400])).expect("send");
    assert_eq!(next_text(&mut by_query)["seq"], 1);
    let other = websocket(server.addr, &format!("/v1/streams/plantB.ws/ws?model=cross&access_token={PLANT_A}"), &[]);
    assert_eq!(other.err().map(|r| r.status), Some(404));

    // No token, right or wrong, is ever written to the log.
    drop((socket, by_query));
    let log = server.log().join("\n");
    for secret in [ADMIN, PLANT_A, READER, "not-a-token-but-long-enough"] {
        assert!(!log.contains(secret), "a token reached the log");
    }
    assert!(server.logged("Request rejected.").iter().any(|l| l["fields"]["code"] == "unauthorized"));

    // SIGHUP reads the file again: a revoked token is refused, a new one served; a file that
    // does not parse keeps the tokens in force.
    const NEW: &str = "new-reader-token-0123456789";
    std::fs::write(&tokens, format!("{ADMIN} read,write,admin,metrics\n{NEW} read\n")).expect("token file");
    server.signal(rustix::process::Signal::HUP);
    let new = bearer(NEW);
    let deadline = Instant::now() + Duration::from_secs(10);
    while get(server.addr, "/v1/streams", &[("authorization", &new)]).status != 200 {
        assert!(Instant::now() < deadline, "SIGHUP did not load the new token");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(get(server.addr, "/v1/streams", &reader).status, 401, "a revoked token still works");
    std::fs::write(&tokens, "short read\n").expect("token file");
    server.signal(rustix::process::Signal::HUP);
    assert!(!server.logged("Token file not reloaded; the previous tokens stay in force.").is_empty());
    assert_eq!(get(server.addr, "/v1/streams", &[("authorization", &new)]).status, 200);
    assert!(!server.log().join("\n").contains(NEW), "a token reached the log");
}

#[test]
fn without_tokens_only_loopback_and_local_names_are_served() {
    let stderr = refusal(serve_command(&["--addr", "0.0.0.0:0"])).log;
    assert!(stderr.contains("--auth-tokens") && stderr.contains("--insecure-no-auth"), "{stderr}");
    let insecure = ServerProcess::start_blocking(&["--addr", "0.0.0.0:0", "--insecure-no-auth"]);
    let local = std::net::SocketAddr::from(([127, 0, 0, 1], insecure.addr.port()));
    assert_eq!(get(local, "/healthz", &[]).status, 200);

    let server = ServerProcess::start_blocking(&["--allowed-origins", "https://ops.example"]);
    let host = format!("localhost:{}", server.addr.port());
    assert_eq!(get(server.addr, "/v1/models", &[("host", &host)]).status, 200);
    let rebound = get(server.addr, "/v1/models", &[("host", "evil.example")]);
    assert_eq!((rebound.status, rebound.code().as_str()), (403, "host_not_allowed"));

    // Cross-site WebSocket hijacking: a page from another origin cannot open a socket.
    let evil = websocket(server.addr, "/v1/streams/s/ws?model=cross", &[("origin", "https://evil.example")]);
    let evil = evil.expect_err("refused");
    assert_eq!((evil.status, evil.code().as_str()), (403, "origin_not_allowed"));
    let own = format!("http://{}", server.addr);
    assert!(websocket(server.addr, "/v1/streams/s/ws?model=cross", &[("origin", &own)]).is_ok(), "same origin");
    assert!(websocket(server.addr, "/v1/streams/s/ws?model=cross", &[("origin", "https://ops.example")]).is_ok());
    assert!(websocket(server.addr, "/v1/streams/s/ws?model=cross", &[]).is_ok(), "no Origin: not a browser");
    let posted = post_frame(server.addr, "s2", &[("origin", "https://evil.example")], 0);
    assert_eq!(posted.status, 403, "cross-site posts too");
}

fn tls_client(cert_pem: &str) -> Arc<tokio_rustls::rustls::ClientConfig> {
    use tokio_rustls::rustls::{self, pki_types::pem::PemObject, pki_types::CertificateDer};
    let mut roots = rustls::RootCertStore::empty();
    for cert in CertificateDer::pem_slice_iter(cert_pem.as_bytes()) {
        roots.add(cert.expect("cert")).expect("root");
    }
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let config = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .expect("versions")
        .with_root_certificates(roots)
        .with_no_client_auth();
    Arc::new(config)
}

/// GET `path` over TLS trusting `cert_pem` only; the status and the certificate the server
/// presented, or `None` when the handshake fails (the server presents another certificate).
fn tls_get(addr: std::net::SocketAddr, cert_pem: &str, path: &str) -> Option<(u16, Vec<u8>)> {
    use tokio_rustls::rustls;
    let name = rustls::pki_types::ServerName::try_from("localhost").expect("name");
    let connection = rustls::ClientConnection::new(tls_client(cert_pem), name).expect("client");
    let mut tls = rustls::StreamOwned::new(connection, TcpStream::connect(addr).expect("connect"));
    tls.write_all(&raw_request(addr, "GET", path, &[], b"")).ok()?;
    let reply = read_reply(&mut tls).ok()?;
    let cert = tls.conn.peer_certificates().and_then(|c| c.first()).map(|c| c.to_vec()).unwrap_or_default();
    Some((reply.status, cert))
}

#[test]
fn tls_serves_and_a_renewed_certificate_is_picked_up_on_change_and_on_sighup() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (cert_path, key_path) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    let issue = || {
        let made = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).expect("certificate");
        std::fs::write(&cert_path, made.cert.pem()).expect("cert");
        std::fs::write(&key_path, made.signing_key.serialize_pem()).expect("key");
        (made.cert.pem(), made.cert.der().to_vec())
    };
    let (first_pem, first_der) = issue();
    let server = ServerProcess::start_blocking(&[
        "--tls-cert",
        cert_path.to_str().expect("path"),
        "--tls-key",
        key_path.to_str().expect("path"),
    ]);
    assert_eq!(tls_get(server.addr, &first_pem, "/healthz"), Some((200, first_der)));
    let addr = server.addr;
    assert!(std::panic::catch_unwind(|| get(addr, "/healthz", &[])).map_or(true, |r| r.status != 200), "no plain HTTP");

    // Renewed in place: served within a few seconds, without a signal.
    let (second_pem, second_der) = issue();
    let deadline = Instant::now() + Duration::from_secs(10);
    while tls_get(server.addr, &second_pem, "/healthz") != Some((200, second_der.clone())) {
        assert!(Instant::now() < deadline, "the renewed certificate was not picked up");
        std::thread::sleep(Duration::from_millis(200));
    }

    // Renewed with the old modification times (as a copy that keeps them would): SIGHUP.
    let stamp = std::fs::metadata(&cert_path).and_then(|m| m.modified()).expect("mtime");
    let (third_pem, third_der) = issue();
    for path in [&cert_path, &key_path] {
        std::fs::File::options().write(true).open(path).and_then(|f| f.set_modified(stamp)).expect("set mtime");
    }
    std::thread::sleep(Duration::from_secs(3));
    assert_eq!(tls_get(server.addr, &second_pem, "/healthz"), Some((200, second_der)), "no change seen yet");
    server.signal(rustix::process::Signal::HUP);
    let deadline = Instant::now() + Duration::from_secs(10);
    while tls_get(server.addr, &third_pem, "/healthz") != Some((200, third_der.clone())) {
        assert!(Instant::now() < deadline, "SIGHUP did not reload the certificate");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(!server.logged("TLS certificate reloaded.").is_empty());
}

#[test]
fn past_the_step_queue_frames_get_503_at_once_and_rate_limits_give_429() {
    // The finding: steps ran on the async workers, so --max-inflight 2 never answered 503.
    let server = ServerProcess::start_blocking(&["--max-inflight", "2"]);
    let addr = server.addr;
    let body = Arc::new(frame_json("lane", 960, 0));
    let replies: Vec<(u16, String, Option<String>)> = std::thread::scope(|scope| {
        let clients: Vec<_> = (0..32)
            .map(|client| {
                let body = body.clone();
                scope.spawn(move || {
                    let mut stream = TcpStream::connect(addr).expect("connect");
                    let path = format!("/v1/streams/lane{client}/frames");
                    (0..40)
                        .map(|_| {
                            let mut head = raw_request(addr, "POST", &path, &[("content-type", "application/json")], &body);
                            // Keep the connection: clients that reconnect per request cannot outrun the steps.
                            let at = head.windows(19).position(|w| w == b"connection: close\r\n").expect("header");
                            head.drain(at..at + 19);
                            stream.write_all(&head).expect("send");
                            let r = read_reply(&mut stream).expect("reply");
                            (r.status, r.code(), r.header("retry-after").map(str::to_string))
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        clients.into_iter().flat_map(|h| h.join().expect("client")).collect()
    });
    let shed = replies.iter().filter(|r| r.0 == 503).count();
    let done = replies.iter().filter(|r| r.0 == 200).count();
    assert!(shed > 0 && done > 0 && shed + done == replies.len(), "{shed} shed, {done} done of {}", replies.len());
    assert!(replies.iter().filter(|r| r.0 == 503).all(|r| r.1 == "overloaded" && r.2.as_deref() == Some("1")));

    let limited = ServerProcess::start_blocking(&["--rate-limit", "5"]);
    let codes: Vec<u16> = (0..20).map(|i| post_frame(limited.addr, "r", &[], i).status).collect();
    assert!(codes[..5].iter().all(|&c| c == 200), "{codes:?}");
    let refused = post_frame(limited.addr, "r", &[], 99);
    assert_eq!((refused.status, refused.code().as_str()), (429, "rate_limited"), "{codes:?}");
    assert!(refused.header("retry-after").and_then(|v| v.parse::<u32>().ok()).is_some_and(|s| s >= 1));
}

#[test]
fn rejections_deletes_and_sockets_get_one_info_line_each_and_accepted_frames_none() {
    let dir = tempfile::tempdir().expect("temp dir");
    let tokens = token_file(&dir);
    let server = ServerProcess::start_blocking(&["--auth-tokens", &tokens]);
    let auth = bearer(ADMIN);
    let with = [("authorization", auth.as_str())];
    for i in 0..5 {
        assert_eq!(post_frame(server.addr, "good", &with, i).status, 200);
    }
    let bad = request(
        server.addr,
        "POST",
        "/v1/streams/s1/frames",
        &[with[0], ("content-type", "application/json")],
        b"{\"frame\": [1,",
    );
    assert_eq!(bad.status, 400);
    assert_eq!(request(server.addr, "DELETE", "/v1/streams/good", &with, b"").status, 204);
    assert_eq!(get(server.addr, "/v1/streams/s1", &[]).status, 401);
    let mut socket = websocket(server.addr, "/v1/streams/w/ws?model=cross", &with).expect("upgraded");
    socket.send(Message::binary(vec![0u8; 400])).expect("send");
    next_text(&mut socket);
    socket.close(None).expect("close");
    while socket.read().is_ok() {}

    let rejected = server.logged("Request rejected.");
    let malformed = rejected.iter().find(|l| l["fields"]["code"] == "malformed_json").expect("a line for the bad frame");
    let f = &malformed["fields"];
    assert_eq!(
        (f["route"].as_str(), f["stream"].as_str(), f["status"].as_u64()),
        (Some("/v1/streams/{stream}/frames"), Some("s1"), Some(400))
    );
    assert!(f["peer"].as_str().is_some_and(|p| p.starts_with("127.0.0.1:")) && f["ms"].is_number(), "{malformed}");
    assert_eq!(f["principal"], "tokens.txt:2");
    assert_eq!(malformed["level"], "INFO");
    assert!(rejected.iter().any(|l| l["fields"]["code"] == "unauthorized" && l["fields"]["stream"] == "s1"));
    let deleted = server.logged("Stream deleted.");
    assert_eq!((deleted.len(), deleted[0]["fields"]["stream"].as_str()), (1, Some("good")));
    assert_eq!(server.logged("WebSocket opened.").len(), 1);
    let closed = server.logged("WebSocket closed.");
    assert_eq!(
        (closed[0]["fields"]["frames"].as_u64(), closed[0]["fields"]["reason"].as_str()),
        (Some(1), Some("client_closed"))
    );
    // Accepted frames are not at INFO, and nothing but expectd's own lines is there by default.
    let lines: Vec<serde_json::Value> = server.log().iter().filter_map(|l| serde_json::from_str(l).ok()).collect();
    assert!(lines.iter().all(|l| l["fields"]["status"] != 200), "an accepted frame at INFO");
    assert!(lines.iter().all(|l| l["target"].as_str().is_some_and(|t| t.starts_with("expectd"))), "dependency noise");
}

#[test]
fn human_logs_into_a_pipe_carry_no_colour_codes_and_bad_model_files_are_named() {
    let server = ServerProcess::start_blocking(&["--log-format", "human"]);
    assert_eq!(get(server.addr, "/v1/streams/nope", &[]).status, 404);
    let deadline = Instant::now() + Duration::from_secs(5);
    while !server.log().iter().any(|l| l.contains("Request rejected.")) {
        assert!(Instant::now() < deadline, "no rejection line: {:?}", server.log());
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(server.log().iter().all(|l| !l.contains('\u{1b}')), "ANSI codes in a pipe: {:?}", server.log());

    let dir = tempfile::tempdir().expect("temp dir");
    std::fs::write(dir.path().join("broken.model"), b"EXPECTD\0garbage").expect("write");
    let stderr = refusal(serve_command(&["--models", dir.path().to_str().expect("path")])).log;
    assert!(stderr.contains("broken.model"), "{stderr}");
}

#[test]
fn a_silent_websocket_is_closed_at_its_idle_timeout_and_pings_keep_one_open() {
    let server = ServerProcess::start_blocking(&["--ws-idle-timeout", "1"]);
    let opened = Instant::now();
    let mut silent = websocket(server.addr, "/v1/streams/quiet/ws?model=cross", &[]).expect("upgraded");
    let mut pinged = websocket(server.addr, "/v1/streams/chatty/ws?model=cross", &[]).expect("upgraded");
    while opened.elapsed() < Duration::from_millis(2500) {
        pinged.send(Message::Ping(Vec::new().into())).expect("ping");
        std::thread::sleep(Duration::from_millis(300));
    }
    let close = loop {
        match silent.read() {
            Ok(Message::Close(frame)) => break frame.expect("a close frame with a code"),
            Ok(_) => continue,
            Err(e) => panic!("the silent socket dropped without a close frame: {e}"),
        }
    };
    assert_eq!(u16::from(close.code), 1000);
    assert!(close.reason.contains("no message for 1 s"), "{}", close.reason);
    pinged.send(Message::binary(vec![0u8; 400])).expect("send");
    assert_eq!(next_text(&mut pinged)["stream"], "chatty", "pings kept the other socket open");
    let closed = server.logged("WebSocket closed.");
    let quiet = closed.iter().find(|l| l["fields"]["stream"] == "quiet").expect("a line for the silent socket");
    assert_eq!(quiet["fields"]["reason"], "idle_timeout");
    assert!(quiet["fields"]["seconds"].as_f64().is_some_and(|s| s < 2.0), "{quiet}");
}

#[test]
fn the_names_dot_and_dot_dot_are_not_streams() {
    // A client or proxy normalises `.` and `..` away, so such a stream could not be reached by
    // the name it was created with.
    let server = ServerProcess::start_blocking(&[]);
    for name in [".", "..", "%2E", "%2e%2E"] {
        let reply = request(
            server.addr,
            "POST",
            &format!("/v1/streams/{name}/frames"),
            &[("content-type", "application/json")],
            &frame_json("cross", 100, 0),
        );
        assert_eq!((reply.status, reply.code().as_str()), (400, "bad_stream_name"), "{name}: {reply:?}");
        assert!(reply.json()["error"]["message"].as_str().is_some_and(|m| m.contains("not . or ..")), "{reply:?}");
    }
    let list = get(server.addr, "/v1/streams", &[]).json();
    assert_eq!(list["streams"].as_array().map(Vec::len), Some(0), "{list}");
    assert_eq!(post_frame(server.addr, "...", &[], 0).status, 200, "three dots is a plain name");
}

#[test]
fn an_oversized_websocket_message_closes_with_1009_and_a_long_name_gets_414_json() {
    let server = ServerProcess::start_blocking(&["--max-body", "1000"]);
    let mut socket = websocket(server.addr, "/v1/streams/s/ws?model=cross", &[]).expect("upgraded");
    socket.send(Message::binary(vec![0u8; 4000])).expect("send");
    let close = loop {
        match socket.read() {
            Ok(Message::Close(frame)) => break frame,
            Ok(_) => continue,
            Err(e) => panic!("the socket dropped without a close frame: {e}"),
        }
    };
    let close = close.expect("a close frame with a code");
    assert_eq!(u16::from(close.code), 1009);
    assert!(close.reason.contains("larger than 1000 bytes"), "{}", close.reason);

    let name = "n".repeat(100_000);
    let reply = get(server.addr, &format!("/v1/streams/{name}"), &[]);
    assert_eq!((reply.status, reply.header("content-type")), (414, Some("application/json")));
    assert_eq!(reply.code(), "uri_too_long");
    let rejected = server.logged("Request rejected.");
    assert!(rejected.iter().any(|l| l["fields"]["code"] == "uri_too_long"));
    assert_eq!(get(server.addr, "/healthz", &[]).status, 200);
}
