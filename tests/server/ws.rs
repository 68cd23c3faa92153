//! The WebSocket route of the real server: ordering under a burst, errors on the socket, and
//! shutdown.

use crate::common::*;
use futures_util::{SinkExt, StreamExt};
use serde_json::{json, Value};
use tokio_tungstenite::tungstenite::Message;

type Socket = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn connect(server: &TestServer, path: &str) -> Socket {
    let (socket, _) = tokio_tungstenite::connect_async(format!("ws://{}{}", server.addr, path)).await.expect("websocket");
    socket
}

async fn next_json(socket: &mut Socket) -> Value {
    loop {
        match socket.next().await {
            Some(Ok(Message::Text(text))) => return serde_json::from_str(&text).expect("JSON reply"),
            Some(Ok(Message::Ping(_) | Message::Pong(_))) => continue,
            other => panic!("expected a text reply, got {other:?}"),
        }
    }
}

fn binary(frame: &[f32]) -> Message {
    Message::binary(frame.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_burst_of_frames_is_answered_in_order_with_the_pure_steps() {
    let server = TestServer::start(config()).await;
    let mut socket = connect(&server, "/v1/streams/burst/ws?model=cross").await;
    let count = 300;
    let frames: Vec<Vec<f32>> = (0..count).map(frame).collect();
    // Binary and text frames mixed, all sent before any reply is read.
    for (i, f) in frames.iter().enumerate() {
        let message = if i % 3 == 0 { Message::text(json!({"frame": f, "seq": i}).to_string()) } else { binary(f) };
        socket.feed(message).await.expect("send");
    }
    socket.flush().await.expect("flush");
    let want = expected_results(&cross(), &frames);
    for (i, want) in want.iter().enumerate() {
        let reply = next_json(&mut socket).await;
        assert_eq!((reply["seq"].as_u64(), reply["stream"].as_str()), (Some(i as u64), Some("burst")), "{reply}");
        assert_reply_matches(&reply, want);
    }
    let metrics = server.metrics().await;
    assert_eq!(metrics.get("expectd_frames_total{model=\"cross\",transport=\"ws\"}"), Some(&(count as f64)));
    assert_eq!(metrics.get("expectd_ws_connections"), Some(&1.0));
    assert_eq!(metrics.get("expectd_ws_message_duration_seconds_count"), Some(&(count as f64)));
    socket.close(None).await.expect("close");
}

#[tokio::test]
async fn errors_come_back_on_the_socket_which_stays_open_and_the_stream_unchanged() {
    let server = TestServer::start(config()).await;
    let mut socket = connect(&server, "/v1/streams/s/ws?model=cross&fields=expectation").await;
    socket.send(Message::text(json!({"frame": frame(0), "seq": 5}).to_string())).await.expect("send");
    assert!(next_json(&mut socket).await["expectation"].is_null());
    let bad = [
        (Message::text("{\"frame\": [1, 2"), "malformed_json"),
        (binary(&[0.5; 7]), "shape_mismatch"),
        (binary(&[f32::INFINITY; 100]), "not_finite"),
        (Message::text(json!({"model": "nope", "frame": frame(1)}).to_string()), "unknown_model"),
        (Message::text(json!({"frame": frame(1), "seq": 4}).to_string()), "stale_seq"),
    ];
    for (message, code) in bad {
        socket.send(message).await.expect("send");
        let reply = next_json(&mut socket).await;
        assert_eq!(reply["error"]["code"], code, "{reply}");
    }
    socket.send(binary(&frame(1))).await.expect("send");
    let reply = next_json(&mut socket).await;
    let want = expected_results(&cross(), &[frame(0), frame(1)]);
    assert_eq!(floats(&reply["expectation"]), want[1].expectation);
    assert_eq!(reply["seq"], 6);
    assert!(reply.get("difference").is_none(), "?fields= applies to the socket");

    // A socket without ?model= works for a bound stream, and for a new one names the model per frame.
    let mut unbound = connect(&server, "/v1/streams/s/ws").await;
    unbound.send(binary(&frame(2))).await.expect("send");
    assert_eq!(next_json(&mut unbound).await["seq"], 7);
    let mut fresh = connect(&server, "/v1/streams/fresh/ws").await;
    fresh.send(binary(&frame(0))).await.expect("send");
    assert_eq!(next_json(&mut fresh).await["error"]["code"], "model_required");
    fresh.send(Message::text(json!({"model": "cross", "frame": frame(0)}).to_string())).await.expect("send");
    assert_eq!(next_json(&mut fresh).await["model"], "cross");
}

#[tokio::test]
async fn upgrades_are_checked_and_shutdown_closes_sockets() {
    let server = TestServer::start(config()).await;
    assert_eq!(server.get("/v1/streams/s/ws").await.json()["error"]["code"], "not_websocket");
    assert_eq!(server.get("/v1/streams/s/ws?model=nope").await.json()["error"]["code"], "unknown_model");
    assert!(tokio_tungstenite::connect_async(format!("ws://{}/v1/streams/bad%20name/ws", server.addr)).await.is_err());
    let mut socket = connect(&server, "/v1/streams/s/ws?model=cross").await;
    socket.send(binary(&frame(0))).await.expect("send");
    next_json(&mut socket).await;
    let started = std::time::Instant::now();
    server.stop().await.expect("clean stop");
    assert!(started.elapsed() < std::time::Duration::from_secs(2), "shutdown did not wait for the open socket");
    match socket.next().await {
        Some(Ok(Message::Close(Some(frame)))) => assert_eq!(u16::from(frame.code), 1001),
        other => panic!("expected a going-away close, got {other:?}"),
    }
}
