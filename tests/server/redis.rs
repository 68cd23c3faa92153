//! `--state redis://`: real `expectd serve` replicas sharing a real `redis-server` of the
//! test's own, each checked against one in-memory server given the same frames: any replica
//! serves any frame with the same bytes, no acknowledged frame is lost to `kill -9`, racing
//! replicas neither lose nor double a step, Redis going away is a 503 and not a corrupt stream,
//! and streams move between a snapshot file and Redis.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use hyper::{Method, StatusCode};
use serde_json::{json, Value};

use crate::common::process::{expectd, RedisProcess, ServerProcess};
use crate::common::{frame, hands_frame, Http, Reply};

/// A replica of the shared state at `redis`.
async fn replica(redis: &RedisProcess) -> ServerProcess {
    ServerProcess::start(&["--state", &redis.url()]).await
}

async fn post(server: &Http, stream: &str, body: &Value) -> Reply {
    server.post_json(&format!("/v1/streams/{stream}/frames"), body).await
}

/// One frame of stream `k`'s model (a hands stream carries the pair state; the others cross).
fn body(k: usize, i: usize, seq: Option<u64>) -> Value {
    let (model, values) = if k == 0 { ("hands", hands_frame(i)) } else { ("cross", frame(i + 10 * k)) };
    let mut b = json!({"model": model, "frame": values});
    if let Some(seq) = seq {
        b["seq"] = seq.into();
    }
    b
}

/// The same request to both; the replies must be the same bytes.
async fn same(reference: &Http, replica: &Http, stream: &str, body: &Value) -> Reply {
    let (want, got) = (post(reference, stream, body).await, post(replica, stream, body).await);
    assert_eq!(got.status, want.status, "{stream}: {:?} vs {:?}", got.body, want.body);
    assert_eq!(got.body, want.body, "{stream}: the replica's reply differs from one in-memory server's");
    got
}

/// A reply without its `replayed` flag (a retry after a crash may find its frame applied or not).
fn unflagged(reply: &Reply) -> Value {
    let mut v = reply.json();
    if let Some(o) = v.as_object_mut() {
        o.remove("replayed");
    }
    v
}

/// Waits up to 10 s for `path` to answer `status`.
async fn until(server: &Http, path: &str, status: StatusCode) {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let got = server.try_request(Method::GET, path, None, bytes::Bytes::new()).await.map(|r| r.status);
        if got == Ok(status) {
            return;
        }
        assert!(Instant::now() < deadline, "{path} still {got:?}, not {status}, after 10 s");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn summary(reply: &Reply) -> (Value, Value, Value) {
    let v = reply.json();
    (v["model"].clone(), v["last_seq"].clone(), v["frames_seen"].clone())
}

#[tokio::test]
async fn replicas_taking_turns_answer_as_one_in_memory_server() {
    let dir = tempfile::tempdir().expect("temp dir");
    let redis = RedisProcess::start(dir.path(), false);
    let (a, b, memory) = (replica(&redis).await, replica(&redis).await, ServerProcess::start(&[]).await);
    // Frame by frame, each stream on the other replica than its last frame.
    for i in 0..6 {
        for k in 0..3 {
            let to = if (i + k) % 2 == 0 { &a } else { &b };
            let reply = same(&memory, to, &format!("s{k}"), &body(k, i, None)).await;
            assert_eq!(reply.status, StatusCode::OK);
        }
    }
    // The seq rules across replicas.
    let r = "rules";
    for seq in 0..4 {
        same(&memory, if seq % 2 == 0 { &a } else { &b }, r, &body(1, seq as usize, Some(seq))).await;
    }
    let retry = same(&memory, &a, r, &body(1, 3, Some(3))).await;
    assert_eq!(retry.json()["replayed"], true, "the last seq again, on the other replica, is the earlier reply");
    assert_eq!(same(&memory, &b, r, &body(1, 9, Some(3))).await.status, StatusCode::CONFLICT, "seq reused");
    assert_eq!(same(&memory, &a, r, &body(1, 1, Some(1))).await.code(), "stale_seq");
    let gap = same(&memory, &b, r, &body(1, 7, Some(7))).await;
    assert_eq!(gap.json()["gap"], true);
    // Without a model: the next seq of the stream's own; a new stream must name one.
    same(&memory, &a, r, &json!({"frame": frame(8)})).await;
    assert_eq!(same(&memory, &b, "new", &json!({"frame": frame(8)})).await.code(), "model_required");
    assert_eq!(same(&memory, &a, r, &json!({"model": "hands", "frame": hands_frame(1)})).await.code(), "model_conflict");
    for server in [&a, &b] {
        assert_eq!(summary(&server.get("/v1/streams/rules").await), summary(&memory.get("/v1/streams/rules").await));
    }
    // DELETE on one replica is seen by the other, whose cache does not bring it back.
    assert_eq!(a.request(Method::DELETE, "/v1/streams/s1", None, bytes::Bytes::new()).await.status, StatusCode::NO_CONTENT);
    assert_eq!(b.get("/v1/streams/s1").await.status, StatusCode::NOT_FOUND);
    let restarted = post(&b, "s1", &body(1, 0, None)).await.json();
    assert_eq!((restarted["seq"].clone(), restarted["gap"].clone()), (json!(0), json!(false)), "a new stream: {restarted}");
    assert_eq!(b.get("/v1/streams/s1").await.json()["frames_seen"], 1);
    // The listing pages through SCAN cursors and names every stream once.
    let mut names = Vec::new();
    let mut after: Option<String> = None;
    for _ in 0..10 {
        let path = match &after {
            Some(c) => format!("/v1/streams?limit=1&after={c}"),
            None => "/v1/streams?limit=1".to_string(),
        };
        let page = a.get(&path).await.json();
        names.extend(page["streams"].as_array().expect("streams").iter().map(|s| s["stream"].as_str().unwrap_or("").to_string()));
        match page["next"].as_str() {
            Some(c) => after = Some(c.to_string()),
            None => break,
        }
    }
    names.sort();
    assert_eq!(names, ["rules", "s0", "s1", "s2"]);
}

#[tokio::test]
async fn kill_9_of_a_replica_loses_no_acknowledged_frame() {
    let dir = tempfile::tempdir().expect("temp dir");
    let redis = RedisProcess::start(dir.path(), false);
    let (a, b, memory) = (replica(&redis).await, replica(&redis).await, ServerProcess::start(&[]).await);
    let frames = 400u64;
    // Frames to A as fast as it answers; killed under them once some are acknowledged.
    let (address, acked) = (a.addr, Arc::new(AtomicU64::new(0)));
    let counted = acked.clone();
    let sender = tokio::spawn(async move {
        let client = Http::new(address);
        for seq in 0..frames {
            let sent = body(2, seq as usize, Some(seq)).to_string();
            match client.try_request(Method::POST, "/v1/streams/k/frames", Some("application/json"), sent).await {
                Ok(r) if r.status == StatusCode::OK => counted.store(seq + 1, Ordering::SeqCst),
                _ => break,
            }
        }
        counted.load(Ordering::SeqCst)
    });
    let deadline = Instant::now() + Duration::from_secs(10);
    while acked.load(Ordering::SeqCst) < 20 {
        assert!(Instant::now() < deadline, "A acknowledged too few frames");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    a.signal(rustix::process::Signal::KILL);
    let acknowledged = tokio::time::timeout(Duration::from_secs(10), sender).await.expect("bounded").expect("sender");
    assert!(acknowledged > 0 && acknowledged < frames, "killed mid-stream ({acknowledged} of {frames} acknowledged)");
    let held = b.get("/v1/streams/k").await.json();
    let last = held["last_seq"].as_u64().expect("the stream is in Redis");
    // Every acknowledged frame is there; the one in flight was applied whole or not at all.
    assert!(last + 1 == acknowledged || last == acknowledged, "last seq {last}, {acknowledged} acknowledged");
    assert_eq!(held["frames_seen"].as_u64(), Some(last + 1));
    let end = (acknowledged + 20).min(frames);
    let mut want = Vec::new();
    for seq in 0..end {
        want.push(unflagged(&post(&memory, "k", &body(2, seq as usize, Some(seq))).await));
    }
    // The client retries from its first unacknowledged seq on B: the uninterrupted run's replies.
    for seq in acknowledged..end {
        let got = post(&b, "k", &body(2, seq as usize, Some(seq))).await;
        assert_eq!(got.status, StatusCode::OK);
        assert_eq!(unflagged(&got), want[seq as usize], "seq {seq} after the kill");
    }
    let next = body(2, 999, None);
    assert_eq!(post(&b, "k", &next).await.body, post(&memory, "k", &next).await.body, "the next expectation");
}

#[tokio::test]
async fn racing_replicas_neither_lose_nor_double_a_step() {
    let dir = tempfile::tempdir().expect("temp dir");
    let redis = RedisProcess::start(dir.path(), false);
    let (a, b, memory) = (replica(&redis).await, replica(&redis).await, ServerProcess::start(&[]).await);
    let per_writer = 25;
    let writers: Vec<_> = [a.addr, b.addr, a.addr, b.addr]
        .into_iter()
        .enumerate()
        .map(|(w, address)| {
            tokio::spawn(async move {
                let client = Http::new(address);
                let mut accepted = Vec::new();
                for i in 0..per_writer {
                    let sent = body(1, 1000 * w + i, None);
                    let r = post(&client, "race", &sent).await;
                    assert_eq!(r.status, StatusCode::OK, "{:?}", r.body);
                    accepted.push((r.json()["seq"].as_u64().expect("seq"), sent, r.body));
                }
                accepted
            })
        })
        .collect();
    let mut accepted = Vec::new();
    for w in writers {
        accepted.extend(tokio::time::timeout(Duration::from_secs(20), w).await.expect("bounded").expect("writer"));
    }
    accepted.sort_by_key(|(seq, _, _)| *seq);
    let seqs: Vec<u64> = accepted.iter().map(|(s, _, _)| *s).collect();
    assert_eq!(seqs, (0..4 * per_writer as u64).collect::<Vec<_>>(), "each frame its own seq, none skipped");
    // A serial replay in seq order gives every reply the racers got.
    for (seq, sent, reply) in &accepted {
        let mut sent = sent.clone();
        sent["seq"] = (*seq).into();
        assert_eq!(&post(&memory, "race", &sent).await.body, reply, "seq {seq}");
    }
    assert_eq!(summary(&a.get("/v1/streams/race").await), summary(&memory.get("/v1/streams/race").await));
    let next = body(1, 5, None);
    assert_eq!(post(&b, "race", &next).await.body, post(&memory, "race", &next).await.body);
    let conflicts = a.metrics().await.get("expectd_state_conflicts_total").copied().unwrap_or(0.0)
        + b.metrics().await.get("expectd_state_conflicts_total").copied().unwrap_or(0.0);
    assert!(conflicts > 0.0, "the writers raced (no compare-and-set was lost)");
}

#[tokio::test]
async fn redis_away_is_503_and_not_ready_then_recovery_with_streams_kept_by_aof() {
    let dir = tempfile::tempdir().expect("temp dir");
    let redis = RedisProcess::start(dir.path(), true);
    let (a, memory) = (replica(&redis).await, ServerProcess::start(&[]).await);
    for i in 0..5 {
        same(&memory, &a, "aof", &body(0, i, None)).await;
    }
    let port = redis.stop();
    let refused = post(&a, "aof", &body(0, 5, None)).await;
    assert_eq!((refused.status, refused.code().as_str()), (StatusCode::SERVICE_UNAVAILABLE, "state_unavailable"));
    assert!(refused.headers.contains_key("retry-after"));
    assert_eq!(a.get("/readyz").await.status, StatusCode::SERVICE_UNAVAILABLE);
    assert_eq!(a.get("/healthz").await.status, StatusCode::OK);
    assert_eq!(a.get("/v1/streams/aof").await.code(), "state_unavailable");
    let redis = RedisProcess::start_at(dir.path(), port, true);
    until(&a, "/readyz", StatusCode::OK).await;
    // Nothing was stepped while Redis was away, and the stream came back from the AOF.
    for i in 5..8 {
        same(&memory, &a, "aof", &body(0, i, None)).await;
    }
    let errors: f64 = a.metrics().await.iter().filter(|(k, _)| k.starts_with("expectd_state_errors_total")).map(|(_, v)| v).sum();
    assert!(errors > 0.0, "errors counted by kind");
    drop(redis);
}

#[tokio::test]
async fn a_snapshot_moves_to_redis_and_back_and_its_streams_go_on() {
    let dir = tempfile::tempdir().expect("temp dir");
    let redis = RedisProcess::start(dir.path(), false);
    let (snapshot, back) = (dir.path().join("state.snap"), dir.path().join("back.snap"));
    let (snapshot_arg, back_arg) = (snapshot.to_str().expect("path"), back.to_str().expect("path"));
    let single = ServerProcess::start(&["--snapshot", snapshot_arg]).await;
    let reference = ServerProcess::start(&[]).await;
    for i in 0..4 {
        for k in 0..2 {
            same(&reference, &single, &format!("m{k}"), &body(k, i, None)).await;
        }
    }
    assert!(single.terminate().await.status.success());
    let imported = expectd(&["state", "import", snapshot_arg, "--to", &redis.url()]).await;
    assert!(imported.status.success(), "{}", String::from_utf8_lossy(&imported.stderr));
    assert!(String::from_utf8_lossy(&imported.stdout).starts_with("2 streams copied"));
    let a = replica(&redis).await;
    for i in 4..6 {
        for k in 0..2 {
            same(&reference, &a, &format!("m{k}"), &body(k, i, None)).await;
        }
    }
    let exported = expectd(&["state", "export", "--from", &redis.url(), "--out", back_arg]).await;
    assert!(exported.status.success(), "{}", String::from_utf8_lossy(&exported.stderr));
    let single = ServerProcess::start(&["--snapshot", back_arg]).await;
    for k in 0..2 {
        same(&reference, &single, &format!("m{k}"), &body(k, 6, None)).await;
    }
}

#[tokio::test]
async fn another_version_of_a_model_is_409_model_mismatch() {
    let dir = tempfile::tempdir().expect("temp dir");
    let redis = RedisProcess::start(dir.path(), false);
    let a = replica(&redis).await;
    assert_eq!(post(&a, "w", &body(1, 0, None)).await.status, StatusCode::OK);
    // A replica whose `cross` has other weights (the built-in one is seed 1).
    let models = tempfile::tempdir().expect("models dir");
    let path = models.path().join("cross.model");
    let trained = expectd(&["train", "cross", "--seed", "2", "--out", path.to_str().expect("path")]).await;
    assert!(trained.status.success(), "{}", String::from_utf8_lossy(&trained.stderr));
    let other = ServerProcess::start(&["--state", &redis.url(), "--models", models.path().to_str().expect("path")]).await;
    let refused = post(&other, "w", &body(1, 1, None)).await;
    assert_eq!((refused.status, refused.code().as_str()), (StatusCode::CONFLICT, "model_mismatch"), "{:?}", refused.body);
    assert_eq!(a.get("/v1/streams/w").await.json()["frames_seen"], 1, "nothing stepped");
}

#[tokio::test]
async fn a_websocket_on_one_replica_and_http_on_the_other_share_a_stream() {
    use futures_util::{SinkExt, StreamExt};
    use tokio_tungstenite::tungstenite::Message;
    let dir = tempfile::tempdir().expect("temp dir");
    let redis = RedisProcess::start(dir.path(), false);
    let (a, b, memory) = (replica(&redis).await, replica(&redis).await, ServerProcess::start(&[]).await);
    let url = format!("ws://{}/v1/streams/mixed/ws?model=cross", a.addr);
    let (mut socket, _) = tokio_tungstenite::connect_async(url).await.expect("websocket");
    for i in 0..6 {
        let sent = body(1, i, None);
        let want = post(&memory, "mixed", &sent).await.body;
        let got = if i % 2 == 0 {
            socket.send(Message::text(sent.to_string())).await.expect("send");
            match tokio::time::timeout(Duration::from_secs(5), socket.next()).await.expect("a reply within 5 s") {
                Some(Ok(Message::Text(text))) => bytes::Bytes::from(text.as_str().to_owned()),
                other => panic!("expected a text reply, got {other:?}"),
            }
        } else {
            post(&b, "mixed", &sent).await.body
        };
        assert_eq!(got, want, "frame {i}");
    }
}

#[tokio::test]
async fn idle_ttl_is_the_keys_expiry_refreshed_by_each_frame() {
    let dir = tempfile::tempdir().expect("temp dir");
    let redis = RedisProcess::start(dir.path(), false);
    let a = ServerProcess::start(&["--state", &redis.url(), "--idle-ttl", "1"]).await;
    let b = replica(&redis).await;
    assert_eq!(post(&a, "ttl", &body(1, 0, None)).await.status, StatusCode::OK);
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert_eq!(post(&a, "ttl", &body(1, 1, None)).await.status, StatusCode::OK);
    tokio::time::sleep(Duration::from_millis(600)).await;
    assert_eq!(b.get("/v1/streams/ttl").await.json()["frames_seen"], 2, "the second frame refreshed the expiry");
    tokio::time::sleep(Duration::from_millis(1000)).await;
    assert_eq!(b.get("/v1/streams/ttl").await.status, StatusCode::NOT_FOUND, "expired a second after its last frame");
}

/// Redis round trips a replica has made, from its metrics.
async fn round_trips(server: &Http) -> u64 {
    let text = server.get("/metrics").await.body;
    let text = String::from_utf8_lossy(&text);
    let line = text.lines().find(|l| l.starts_with("expectd_state_round_trip_seconds_count")).expect("the round-trip histogram");
    line.rsplit(' ').next().and_then(|v| v.parse().ok()).expect("a count")
}

#[tokio::test]
async fn a_full_replica_cache_lets_the_least_recently_stepped_stream_go() {
    let dir = tempfile::tempdir().expect("temp dir");
    let redis = RedisProcess::start(dir.path(), false);
    let a = ServerProcess::start(&["--state", &redis.url(), "--max-streams", "4"]).await;
    for (i, k) in [1, 2, 3, 4, 1, 2, 3, 5].into_iter().enumerate() {
        assert_eq!(post(&a, &format!("s{k}"), &body(k, i, None)).await.status, StatusCode::OK);
    }
    // s4 was the least recently stepped when s5 came: the others are still cached, one round
    // trip a frame (the compare-and-set); s4 needs its record read first.
    let before = round_trips(&a).await;
    for k in [1, 2, 3, 5] {
        assert_eq!(post(&a, &format!("s{k}"), &body(k, 9, None)).await.status, StatusCode::OK);
    }
    assert_eq!(round_trips(&a).await - before, 4, "a cached stream costs one round trip");
    assert_eq!(post(&a, "s4", &body(4, 9, None)).await.status, StatusCode::OK);
    assert_eq!(round_trips(&a).await - before, 6, "an evicted one is read again");
}
