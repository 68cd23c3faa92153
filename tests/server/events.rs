//! Server-Sent Events without a browser: order, `Last-Event-ID` resume, the overview's events,
//! a slow subscriber dropped without slowing the stream, and tokens with prefixes.

use std::time::{Duration, Instant};

use crate::common::*;
use bytes::Bytes;
use http_body_util::{BodyExt, Empty};
use hyper::body::Incoming;
use hyper::{Method, Request, StatusCode};
use hyper_util::client::legacy::Client;
use hyper_util::rt::TokioExecutor;
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// One event as a client parses it.
#[derive(Debug)]
pub struct Sse {
    pub id: Option<u64>,
    pub event: String,
    pub data: Value,
}

/// An open event stream.
pub struct Events {
    pub status: StatusCode,
    pub content_type: String,
    body: Incoming,
    text: String,
}

impl Events {
    pub async fn open(addr: std::net::SocketAddr, path: &str, headers: &[(&str, &str)]) -> Events {
        let client = Client::builder(TokioExecutor::new()).build_http::<Empty<Bytes>>();
        let mut request = Request::builder().method(Method::GET).uri(format!("http://{addr}{path}"));
        for (k, v) in headers {
            request = request.header(*k, *v);
        }
        let response = tokio::time::timeout(Duration::from_secs(5), client.request(request.body(Empty::new()).expect("request")))
            .await
            .expect("bounded")
            .expect("response");
        let content_type = response.headers().get("content-type").and_then(|v| v.to_str().ok()).unwrap_or_default().to_string();
        Events { status: response.status(), content_type, body: response.into_body(), text: String::new() }
    }

    /// The next event (keep-alive comments skipped); `None` when the stream ends or nothing
    /// comes within `wait`.
    pub async fn next_within(&mut self, wait: Duration) -> Option<Sse> {
        let deadline = tokio::time::Instant::now() + wait;
        loop {
            if let Some(end) = self.text.find("\n\n") {
                let block: String = self.text.drain(..end + 2).collect();
                let (mut id, mut event, mut data) = (None, String::from("message"), String::new());
                for line in block.lines() {
                    if let Some(v) = line.strip_prefix("id:") {
                        id = v.trim().parse().ok();
                    } else if let Some(v) = line.strip_prefix("event:") {
                        event = v.trim().to_string();
                    } else if let Some(v) = line.strip_prefix("data:") {
                        data.push_str(v.trim_start());
                    }
                }
                if data.is_empty() && id.is_none() {
                    continue;
                }
                return Some(Sse { id, event, data: serde_json::from_str(&data).unwrap_or(Value::Null) });
            }
            let frame = tokio::time::timeout_at(deadline, self.body.frame()).await.ok()??.ok()?;
            if let Ok(bytes) = frame.into_data() {
                self.text.push_str(&String::from_utf8_lossy(&bytes));
            }
        }
    }

    pub async fn next(&mut self) -> Sse {
        self.next_within(Duration::from_secs(5)).await.expect("an event within 5 s")
    }
}

#[tokio::test]
async fn a_streams_events_come_in_step_order_with_what_the_reply_said() {
    let server = TestServer::start(config()).await;
    let missing = Events::open(server.addr, "/v1/streams/nobody/events", &[]).await;
    assert_eq!(missing.status, StatusCode::NOT_FOUND);
    assert_eq!(server.frame("s", "cross", None, &frame(0)).await.status, StatusCode::OK);
    let mut events = Events::open(server.addr, "/v1/streams/s/events", &[]).await;
    assert_eq!((events.status, events.content_type.as_str()), (StatusCode::OK, "text/event-stream"));
    let mut overview = Events::open(server.addr, "/v1/events", &[]).await;
    let mut replies = Vec::new();
    for i in 1..=20 {
        replies.push(server.frame("s", "cross", None, &frame(i)).await.json());
    }
    let mut last_id = 0;
    for reply in &replies {
        let e = events.next().await;
        assert_eq!(e.event, "step");
        let id = e.id.expect("an id");
        assert!(id > last_id, "ids increase: {id} after {last_id}");
        last_id = id;
        assert_eq!(e.data["seq"], reply["seq"], "in step order");
        assert_eq!(e.data["fault_score"], reply["fault_score"]);
        assert_eq!(e.data["output"], reply["output"]);
        assert_eq!(e.data["gap"], false);
        assert!(e.data["statistic"].is_number() && e.data["alarm"].is_boolean(), "{}", e.data);
    }
    // The overview coalesces: fewer `stepped` events than frames, the last one up to date.
    let mut stepped = 0;
    let mut newest = Value::Null;
    while let Some(e) = overview.next_within(Duration::from_millis(600)).await {
        assert_eq!((e.event.as_str(), e.data["stream"].as_str()), ("stepped", Some("s")));
        stepped += 1;
        newest = e.data;
    }
    assert!((1..20).contains(&stepped), "{stepped} stepped events for 20 frames");
    assert_eq!(newest["last_seq"], 20);
    assert_eq!(newest["frames_seen"], 21);

    // A new stream is `created`; a deleted one ends its own stream of events.
    server.frame("t", "cross", None, &frame(0)).await;
    let created = overview.next().await;
    assert_eq!((created.event.as_str(), created.data["stream"].as_str()), ("created", Some("t")));
    assert_eq!(server.request(Method::DELETE, "/v1/streams/s", None, Bytes::new()).await.status, StatusCode::NO_CONTENT);
    let gone = events.next().await;
    assert_eq!((gone.event.as_str(), gone.data["stream"].as_str()), ("deleted", Some("s")));
    assert!(events.next_within(Duration::from_secs(2)).await.is_none(), "the stream's events end with it");
    let deleted = overview.next().await;
    assert_eq!((deleted.event.as_str(), deleted.data["stream"].as_str()), ("deleted", Some("s")));
    // A position's output comes without its units: the reply's output less `units`.
    assert_eq!(server.frame("lane1", "lane", None, &vec![0.0; 960]).await.status, StatusCode::OK);
    let mut lane = Events::open(server.addr, "/v1/streams/lane1/events", &[]).await;
    let reply = server.frame("lane1", "lane", None, &vec![0.1; 960]).await.json();
    let e = lane.next().await;
    let mut expected = reply["output"].clone();
    assert!(expected.as_object_mut().and_then(|o| o.remove("units")).is_some(), "the reply has units");
    assert_eq!(e.data["output"], expected);
    server.stop().await.expect("a clean stop with subscribers open");
}

#[tokio::test]
async fn last_event_id_resumes_where_the_ring_still_holds_the_events() {
    let server = TestServer::start(config()).await;
    server.frame("s", "cross", None, &frame(0)).await;
    let mut first = Events::open(server.addr, "/v1/streams/s/events", &[]).await;
    for i in 1..=3 {
        server.frame("s", "cross", None, &frame(i)).await;
    }
    let mut seen = 0;
    for _ in 0..3 {
        seen = first.next().await.id.expect("id");
    }
    drop(first);
    for i in 4..=8 {
        server.frame("s", "cross", None, &frame(i)).await;
    }
    let last = seen.to_string();
    let mut resumed = Events::open(server.addr, "/v1/streams/s/events", &[("last-event-id", &last)]).await;
    let seqs: Vec<u64> = {
        let mut seqs = Vec::new();
        for _ in 0..5 {
            let e = resumed.next().await;
            assert_eq!(e.id, Some(seen + seqs.len() as u64 + 1), "the missed events, in order");
            seqs.push(e.data["seq"].as_u64().expect("seq"));
        }
        seqs
    };
    assert_eq!(seqs, vec![4, 5, 6, 7, 8]);
    assert!(resumed.next_within(Duration::from_millis(300)).await.is_none(), "nothing twice");

    // Older than the ring holds: what it still has, after a `lagged` saying how much is gone.
    let ring = 512;
    for i in 9..(9 + ring as usize + 10) {
        server.frame("s", "cross", None, &frame(i)).await;
    }
    let mut late = Events::open(server.addr, "/v1/streams/s/events", &[("last-event-id", "1")]).await;
    let lagged = late.next().await;
    assert_eq!(lagged.event, "lagged");
    let newest = 8 + ring + 10;
    assert_eq!(lagged.data["missed"].as_u64(), Some(newest - ring - 1));
    assert_eq!(late.next().await.id, Some(newest - ring + 1));
    server.stop().await.expect("stop");
}

#[tokio::test]
async fn a_subscriber_that_reads_nothing_is_dropped_behind_and_the_stream_never_waits() {
    let server = TestServer::start(expectd::server::ServerConfig { event_buffer: 8, ..config() }).await;
    let run = expectd::tasks::wafer::generator::generate(400, 3);
    let traces: Vec<Vec<f32>> = run.traces.rows().into_iter().map(|r| r.to_vec()).collect();
    assert_eq!(server.frame("w", "wafer", None, &traces[0]).await.status, StatusCode::OK);
    // A socket with a small receive buffer that never reads: its events pile up on the server.
    let socket = tokio::net::TcpSocket::new_v4().expect("socket");
    socket.set_recv_buffer_size(4096).expect("buffer");
    let mut stalled = socket.connect(server.addr).await.expect("connect");
    stalled.write_all(b"GET /v1/streams/w/events HTTP/1.1\r\nhost: 127.0.0.1\r\n\r\n").await.expect("request");
    let mut watched = Events::open(server.addr, "/v1/streams/w/events", &[]).await;
    tokio::time::sleep(Duration::from_millis(100)).await;

    let start = Instant::now();
    let mut slowest = Duration::ZERO;
    for round in 0..5 {
        for t in &traces[1..] {
            let at = Instant::now();
            let reply = server.frame("w", "wafer", None, t).await;
            slowest = slowest.max(at.elapsed());
            assert_eq!(reply.status, StatusCode::OK, "round {round}");
        }
    }
    let frames = 5 * (traces.len() - 1);
    let elapsed = start.elapsed();
    assert!(slowest < Duration::from_millis(500), "a frame waited {slowest:?} for a watcher");
    eprintln!("{frames} frames in {elapsed:?} with a stalled watcher; slowest {slowest:?}");

    // The stalled subscriber, read at last: it was told what it missed.
    let mut text = Vec::new();
    let mut buf = vec![0u8; 1 << 16];
    let read_all = async {
        while let Ok(n) = stalled.read(&mut buf).await {
            if n == 0 {
                break;
            }
            text.extend_from_slice(&buf[..n]);
            if text.windows(13).any(|w| w == b"event: lagged") {
                break;
            }
        }
    };
    let _ = tokio::time::timeout(Duration::from_secs(5), read_all).await;
    let text = String::from_utf8_lossy(&text);
    assert!(text.contains("event: lagged"), "the stalled page was told it fell behind");

    // The other watcher was not read during the burst either: it has every step in order, or
    // was told where it fell behind.
    let (mut steps, mut told, mut last_seq) = (0, false, 0);
    while let Some(e) = watched.next_within(Duration::from_millis(500)).await {
        match e.event.as_str() {
            "lagged" => told = true,
            "step" => {
                let seq = e.data["seq"].as_u64().expect("seq");
                assert!(seq > last_seq, "in order");
                (steps, last_seq) = (steps + 1, seq);
            }
            other => panic!("unexpected {other}"),
        }
    }
    assert!(told || steps == frames, "{steps} of {frames} steps, and not told");
    server.frame("w", "wafer", None, &traces[1]).await;
    let e = watched.next().await;
    assert_eq!(e.event, "step");
    assert_eq!(e.data["trace"]["input"].as_array().map(Vec::len), Some(traces[1].len()), "a trace's arrays ride along");
    server.stop().await.expect("stop");
}

#[tokio::test]
async fn events_obey_the_tokens_scope_and_prefix() {
    const WRITER: &str = "writer-token-0123456789abc";
    const PLANT_A: &str = "plantA-token-0123456789abc";
    let dir = tempfile::tempdir().expect("temp dir");
    let tokens = dir.path().join("tokens.txt");
    std::fs::write(&tokens, format!("{WRITER} read,write\n{PLANT_A} read plantA.\n")).expect("token file");
    let server = TestServer::start(expectd::server::ServerConfig { auth_tokens: Some(tokens), ..config() }).await;
    let post = |stream: &'static str, i: usize| {
        let body = serde_json::json!({"model": "cross", "frame": frame(i)}).to_string();
        let request = Request::builder()
            .method(Method::POST)
            .uri(format!("http://{}/v1/streams/{stream}/frames", server.addr))
            .header("content-type", "application/json")
            .header("authorization", format!("Bearer {WRITER}"))
            .body(http_body_util::Full::new(Bytes::from(body)))
            .expect("request");
        let client = Client::builder(TokioExecutor::new()).build_http();
        async move { client.request(request).await.expect("response").status() }
    };
    assert_eq!(post("plantA.cam", 0).await, StatusCode::OK);
    assert_eq!(post("plantB.cam", 0).await, StatusCode::OK);

    assert_eq!(Events::open(server.addr, "/v1/events", &[]).await.status, StatusCode::UNAUTHORIZED);
    let plant_a = format!("Bearer {PLANT_A}");
    let hidden = Events::open(server.addr, "/v1/streams/plantB.cam/events", &[("authorization", &plant_a)]).await;
    assert_eq!(hidden.status, StatusCode::NOT_FOUND, "another prefix's stream is as missing");
    let mut own = Events::open(server.addr, "/v1/streams/plantA.cam/events", &[("authorization", &plant_a)]).await;
    assert_eq!(own.status, StatusCode::OK);
    let mut overview = Events::open(server.addr, "/v1/events", &[("authorization", &plant_a)]).await;
    assert_eq!(overview.status, StatusCode::OK);
    for i in 1..=3 {
        assert_eq!(post("plantB.cam", i).await, StatusCode::OK);
        assert_eq!(post("plantA.cam", i).await, StatusCode::OK);
    }
    assert_eq!(own.next().await.data["stream"], "plantA.cam");
    let mut streams = std::collections::BTreeSet::new();
    while let Some(e) = overview.next_within(Duration::from_millis(600)).await {
        streams.insert(e.data["stream"].as_str().unwrap_or_default().to_string());
    }
    assert_eq!(streams.into_iter().collect::<Vec<_>>(), vec!["plantA.cam".to_string()], "only its own prefix");
    server.stop().await.expect("stop");
}
