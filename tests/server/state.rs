//! Bounded state and continuity: LRU eviction, idle TTL, snapshots on shutdown and on a timer,
//! and a restarted server continuing every stream.

use std::time::Duration;

use crate::common::*;
use hyper::StatusCode;

#[tokio::test]
async fn past_max_streams_the_least_recently_used_is_evicted_and_counted() {
    let mut config = config();
    config.store.max_streams = 3;
    let server = TestServer::start(config).await;
    for name in ["a", "b", "c"] {
        server.frame(name, "cross", None, &frame(0)).await;
    }
    server.frame("a", "cross", None, &frame(1)).await;
    server.get("/v1/streams/b").await; // reading a summary is not a use
    server.frame("d", "cross", None, &frame(0)).await;
    assert_eq!(server.get("/v1/streams/b").await.status, StatusCode::NOT_FOUND);
    for name in ["a", "c", "d"] {
        assert_eq!(server.get(&format!("/v1/streams/{name}")).await.status, StatusCode::OK, "{name}");
    }
    let metrics = server.metrics().await;
    assert_eq!(metrics.get("expectd_stream_evictions_total{reason=\"capacity\"}"), Some(&1.0));
    assert_eq!(metrics.get("expectd_active_streams"), Some(&3.0));
}

#[tokio::test]
async fn idle_streams_are_forgotten_after_the_ttl() {
    let mut config = config();
    config.store.idle_ttl = Duration::from_millis(150);
    let server = TestServer::start(config).await;
    server.frame("idle", "cross", None, &frame(0)).await;
    assert_eq!(server.get("/v1/streams/idle").await.status, StatusCode::OK);
    let mut gone = false;
    for _ in 0..40 {
        tokio::time::sleep(Duration::from_millis(50)).await;
        if server.get("/v1/streams/idle").await.status == StatusCode::NOT_FOUND {
            gone = true;
            break;
        }
    }
    assert!(gone, "the idle stream was not forgotten");
    assert_eq!(server.metrics().await.get("expectd_stream_evictions_total{reason=\"idle\"}"), Some(&1.0));
}

#[tokio::test]
async fn a_restarted_server_continues_every_stream_as_if_it_had_not_stopped() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("state.snap");
    let with_snapshot = || {
        let mut c = config();
        c.snapshot = Some(path.clone());
        c.snapshot_every = None;
        c
    };
    let first = TestServer::start(with_snapshot()).await;
    let reference = TestServer::start(config()).await;
    for stream in ["one", "two"] {
        for i in 0..4 {
            let seq = Some(100 + i as u64);
            assert_eq!(first.frame(stream, "cross", seq, &frame(i)).await.status, StatusCode::OK);
            reference.frame(stream, "cross", seq, &frame(i)).await;
        }
    }
    // A stream of the two-hand pair model: its second track and counters are state too.
    for i in 0..4 {
        assert_eq!(first.frame("hands", "hands", None, &hands_frame(i)).await.status, StatusCode::OK);
        reference.frame("hands", "hands", None, &hands_frame(i)).await;
    }
    let last_reply = first.frame("one", "cross", Some(103), &frame(3)).await.body;
    let summary = first.get("/v1/streams/two").await.json();
    first.stop().await.expect("clean stop");
    assert!(path.exists(), "snapshot written on shutdown");

    let restarted = TestServer::start(with_snapshot()).await;
    assert_eq!(restarted.get("/v1/streams/two").await.json(), summary);
    assert_eq!(restarted.frame("one", "cross", Some(103), &frame(3)).await.body, last_reply, "a retry still replays");
    for stream in ["one", "two"] {
        for i in 4..6 {
            let seq = Some(100 + i as u64);
            let got = restarted.frame(stream, "cross", seq, &frame(i)).await;
            let want = reference.frame(stream, "cross", seq, &frame(i)).await;
            assert_eq!(got.status, StatusCode::OK);
            assert_eq!(got.body, want.body, "{stream} frame {i}");
        }
    }
    for i in 4..8 {
        let (got, want) = (
            restarted.frame("hands", "hands", None, &hands_frame(i)).await,
            reference.frame("hands", "hands", None, &hands_frame(i)).await,
        );
        assert_eq!(got.status, StatusCode::OK);
        assert_eq!(got.body, want.body, "hands frame {i}");
        let output = &got.json()["output"];
        assert!(output["track"]["x"].is_number() && output["partner"]["track"]["x"].is_number(), "{output}");
    }
    restarted.stop().await.expect("stop");

    // With every generation corrupt the server refuses to start rather than lose state
    // silently (one corrupt generation falls back to the other: tests/server/robust.rs). A
    // server that started anyway would serve forever, hence the timeout.
    std::fs::write(&path, b"not a snapshot").expect("write");
    std::fs::write(dir.path().join("state.snap.prev"), b"not a snapshot either").expect("write");
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let run = expectd::server::run(listener, with_snapshot(), std::future::pending());
    let started = tokio::time::timeout(Duration::from_secs(20), run).await;
    assert!(matches!(started, Ok(Err(_))), "a server with no valid snapshot generation must not start");
}

#[tokio::test]
async fn snapshots_are_also_written_while_running() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("state.snap");
    let mut config = config();
    config.snapshot = Some(path.clone());
    config.snapshot_every = Some(Duration::from_millis(100));
    let server = TestServer::start(config).await;
    server.frame("s", "cross", None, &frame(0)).await;
    let mut written = false;
    for _ in 0..40 {
        tokio::time::sleep(Duration::from_millis(50)).await;
        if path.exists() {
            written = true;
            break;
        }
    }
    assert!(written, "no periodic snapshot");
    server.stop().await.expect("stop");
}
