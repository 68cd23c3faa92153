//! The Open Inference Protocol on the real server, in-process: REST inference with JSON and
//! binary tensors both ways equal to the native replies, the binary framing and the protocol's
//! error shape, tokens and prefixes, and the gRPC service (unary and streaming) through the
//! generated tonic client, and the gRPC listener's limits, metrics and log lines on a real
//! `expectd serve`. (`tests/oip/` drives the same with Triton's own clients.)

use std::collections::HashMap;
use std::time::Duration;

use bytes::Bytes;
use expectd::server::oip::proto::grpc_inference_service_client::GrpcInferenceServiceClient;
use expectd::server::oip::proto::infer_parameter::ParameterChoice;
use expectd::server::oip::proto::model_infer_request::InferInputTensor;
use expectd::server::oip::proto::{
    InferParameter, InferTensorContents, ModelInferRequest, ModelInferResponse, ServerLiveRequest,
};
use http_body_util::{BodyExt, Full};
use hyper::{Method, Request, StatusCode};
use hyper_util::client::legacy::Client;
use hyper_util::rt::TokioExecutor;
use serde_json::{json, Value};

use crate::common::process::ServerProcess;
use crate::common::*;

const HEADER: &str = "inference-header-content-length";

fn le(frame: &[f32]) -> Vec<u8> {
    frame.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// A v2 request for a cross frame: JSON data, or binary data after the JSON head.
fn infer_body(frame: &[f32], params: Value, binary: bool) -> (Vec<u8>, Option<usize>) {
    let mut input = json!({"name": "frame", "shape": [10, 10], "datatype": "FP32"});
    let mut request = json!({"parameters": params, "inputs": []});
    if binary {
        input["parameters"] = json!({"binary_data_size": frame.len() * 4});
        request["parameters"]["binary_data_output"] = json!(true);
    } else {
        input["data"] = json!(frame);
    }
    request["inputs"] = json!([input]);
    let mut body = request.to_string().into_bytes();
    let head = body.len();
    if binary {
        body.extend_from_slice(&le(frame));
    }
    (body, binary.then_some(head))
}

struct V2Reply {
    status: StatusCode,
    json: Value,
    binary: Bytes,
}

async fn post(server: &TestServer, path: &str, body: Vec<u8>, head: Option<usize>, token: Option<&str>) -> V2Reply {
    let mut request = Request::builder().method(Method::POST).uri(format!("http://{}{path}", server.addr));
    if let Some(n) = head {
        request = request.header(HEADER, n.to_string());
    }
    if let Some(t) = token {
        request = request.header("authorization", format!("Bearer {t}"));
    }
    let client = Client::builder(TokioExecutor::new()).build_http();
    let response = client.request(request.body(Full::new(Bytes::from(body))).expect("request")).await.expect("response");
    let status = response.status();
    let head = response.headers().get(HEADER).and_then(|v| v.to_str().ok()).and_then(|v| v.parse::<usize>().ok());
    let body = response.into_body().collect().await.expect("body").to_bytes();
    let split = head.unwrap_or(body.len());
    V2Reply { status, json: serde_json::from_slice(&body[..split]).unwrap_or(Value::Null), binary: body.slice(split..) }
}

/// The reply's outputs by name, as f32 values (binary ones read from after the JSON).
fn outputs(reply: &V2Reply) -> HashMap<String, Vec<f32>> {
    let mut at = 0;
    let mut named = HashMap::new();
    for o in reply.json["outputs"].as_array().expect("outputs") {
        let name = o["name"].as_str().expect("name").to_string();
        let values = match o["parameters"]["binary_data_size"].as_u64() {
            Some(n) => {
                let bytes = &reply.binary[at..at + n as usize];
                at += n as usize;
                match o["datatype"].as_str() {
                    Some("INT64") => vec![i64::from_le_bytes(bytes.try_into().expect("8 bytes")) as f32],
                    _ => bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
                }
            }
            None => floats(&o["data"]).expect("data"),
        };
        named.insert(name, values);
    }
    assert_eq!(at, reply.binary.len(), "every binary byte belongs to an output");
    named
}

/// The native reply's members under the protocol's names (cross: a class model).
fn native(reply: &Value) -> HashMap<String, Vec<f32>> {
    let mut named = HashMap::new();
    named.insert("output".into(), floats(&reply["output"]["probabilities"]).expect("probabilities"));
    named.insert("class".into(), vec![reply["output"]["class"].as_u64().expect("class") as f32]);
    for name in ["expectation", "difference"] {
        if let Some(v) = floats(&reply[name]) {
            named.insert(name.into(), v);
        }
    }
    named.insert("fault_score".into(), vec![reply["fault_score"].as_f64().expect("score") as f32]);
    named
}

fn bits(named: &HashMap<String, Vec<f32>>) -> Vec<(String, Vec<u32>)> {
    let mut v: Vec<_> = named.iter().map(|(k, v)| (k.clone(), v.iter().map(|x| x.to_bits()).collect())).collect();
    v.sort();
    v
}

#[tokio::test]
async fn rest_replies_equal_the_native_ones_with_json_and_binary_tensors() {
    let server = TestServer::start(config()).await;
    for binary in [false, true] {
        let stream = format!("v2-{binary}");
        for i in 0..4 {
            let params = json!({"sequence_id": stream, "sequence_start": i == 0});
            let (body, head) = infer_body(&frame(i), params, binary);
            let reply = post(&server, "/v2/models/cross/infer", body, head, None).await;
            assert_eq!(reply.status, StatusCode::OK, "{}", reply.json);
            assert_eq!(reply.json["model_name"], "cross");
            assert_eq!(
                (reply.json["parameters"]["seq"].as_u64(), reply.json["parameters"]["stream"].as_str()),
                (Some(i as u64), Some(stream.as_str()))
            );
            let twin = server.frame(&format!("twin-{binary}"), "cross", None, &frame(i)).await.json();
            assert_eq!(bits(&outputs(&reply)), bits(&native(&twin)), "frame {i}, binary {binary}");
            assert_eq!(outputs(&reply).contains_key("expectation"), i > 0, "no expectation on a first frame");
        }
        // The stream is the native one: the native route continues it.
        assert_eq!(server.get(&format!("/v1/streams/{stream}")).await.json()["frames_seen"], 4);
        let next = server.frame(&stream, "cross", None, &frame(4)).await.json();
        let twin = server.frame(&format!("twin-{binary}"), "cross", None, &frame(4)).await.json();
        assert_eq!(next["expectation"], twin["expectation"]);
    }
    // Only the outputs asked for, in the order asked, each as it asked.
    let mut request: Value = serde_json::from_slice(&infer_body(&frame(0), json!({}), false).0).expect("json");
    request["outputs"] = json!([{"name": "fault_score"}, {"name": "output", "parameters": {"binary_data": true}}]);
    let reply = post(&server, "/v2/models/cross/infer", request.to_string().into_bytes(), None, None).await;
    let names: Vec<&str> = reply.json["outputs"].as_array().expect("outputs").iter().filter_map(|o| o["name"].as_str()).collect();
    assert_eq!(names, ["fault_score", "output"]);
    let (json_output, binary_output) = (&reply.json["outputs"][0], &reply.json["outputs"][1]);
    assert!(json_output["data"].is_array() && json_output.get("parameters").is_none());
    assert!(binary_output["parameters"]["binary_data_size"].as_u64().is_some() && binary_output.get("data").is_none());
    assert_eq!(outputs(&reply)["output"], native(&server.frame("twin-asked", "cross", None, &frame(0)).await.json())["output"]);
    server.stop().await.expect("stop");
}

#[tokio::test]
async fn retries_stale_seqs_and_bad_tensors_get_the_native_statuses_in_the_protocols_shape() {
    let server = TestServer::start(config()).await;
    let send = |params: Value, i: usize| {
        let (body, head) = infer_body(&frame(i), params, true);
        post(&server, "/v2/models/cross/infer", body, head, None)
    };
    assert_eq!(send(json!({"sequence_id": 7, "seq": 5}), 0).await.status, StatusCode::OK);
    let retry = send(json!({"sequence_id": 7, "seq": 5}), 0).await;
    assert_eq!((retry.status, retry.json["parameters"]["replayed"].as_bool()), (StatusCode::OK, Some(true)));
    let summary = server.get("/v1/streams/7").await.json();
    let refused = [
        (send(json!({"sequence_id": 7, "seq": 4}), 1).await, StatusCode::CONFLICT, "older than"),
        (send(json!({"sequence_id": 7, "seq": 5}), 1).await, StatusCode::CONFLICT, "another frame"),
        (send(json!({"sequence_id": "a/b"}), 1).await, StatusCode::BAD_REQUEST, "stream names"),
        (send(json!({"sequence_id": 7, "sequence_end": "yes"}), 1).await, StatusCode::BAD_REQUEST, "a boolean"),
    ];
    for (reply, status, words) in refused {
        assert_eq!(reply.status, status, "{}", reply.json);
        let message = reply.json["error"].as_str().unwrap_or_else(|| panic!("the protocol's error shape: {}", reply.json));
        assert!(message.contains(words), "{message}");
        assert_eq!(reply.json.as_object().map(|o| o.len()), Some(1));
    }
    // The binary framing: a header past the body, sizes that do not add up, an unknown output.
    let (body, head) = infer_body(&frame(1), json!({"sequence_id": 7}), true);
    let over = post(&server, "/v2/models/cross/infer", body.clone(), Some(body.len() + 1), None).await;
    let short = post(&server, "/v2/models/cross/infer", body[..body.len() - 4].to_vec(), head, None).await;
    let (json_body, _) = infer_body(&frame(1), json!({"sequence_id": 7}), false);
    let mut unknown: Value = serde_json::from_slice(&json_body).expect("json");
    unknown["outputs"] = json!([{"name": "track"}]);
    let unknown = post(&server, "/v2/models/cross/infer", unknown.to_string().into_bytes(), None, None).await;
    let bad_json = post(&server, "/v2/models/cross/infer", b"{\"inputs\": [".to_vec(), None, None).await;
    for (reply, words) in
        [(over, "length of the JSON"), (short, "binary data"), (unknown, "no output \"track\""), (bad_json, "malformed JSON")]
    {
        assert_eq!(reply.status, StatusCode::BAD_REQUEST, "{}", reply.json);
        assert!(reply.json["error"].as_str().is_some_and(|m| m.contains(words)), "{}", reply.json);
    }
    assert_eq!(server.get("/v1/streams/7").await.json(), summary, "no refusal touched the stream");
    // Routes and methods outside the table keep their statuses.
    assert_eq!(server.get("/v2/models/nope").await.status, StatusCode::NOT_FOUND);
    assert_eq!(server.get("/v2/models/cross/infer").await.status, StatusCode::METHOD_NOT_ALLOWED);
    let version = server.get("/v1/models").await.json()["models"][0]["version"].as_str().expect("version").to_string();
    assert_eq!(server.get(&format!("/v2/models/cross/versions/{version}/ready")).await.status, StatusCode::OK);
    assert_eq!(server.get("/v2/models/cross/versions/0/ready").await.status, StatusCode::NOT_FOUND);
    server.stop().await.expect("stop");
}

#[tokio::test]
async fn inference_needs_write_and_a_tokens_prefix_bounds_its_sequences() {
    const WRITER: &str = "plantA-writer-0123456789";
    const READER: &str = "reader-token-0123456789a";
    let dir = tempfile::tempdir().expect("temp dir");
    let tokens = dir.path().join("tokens.txt");
    std::fs::write(&tokens, format!("{WRITER} read,write plantA.\n{READER} read\n")).expect("token file");
    let server = TestServer::start(expectd::server::ServerConfig { auth_tokens: Some(tokens), ..config() }).await;
    let infer = |sequence: &str, token: Option<&'static str>| {
        let (body, head) = infer_body(&frame(0), json!({"sequence_id": sequence}), true);
        post(&server, "/v2/models/cross/infer", body, head, token)
    };
    assert_eq!(infer("plantA.cam", None).await.status, StatusCode::UNAUTHORIZED);
    let forbidden = infer("plantA.cam", Some(READER)).await;
    assert_eq!(forbidden.status, StatusCode::FORBIDDEN);
    assert!(forbidden.json["error"].as_str().is_some_and(|m| m.contains("write")), "{}", forbidden.json);
    assert_eq!(infer("plantA.cam", Some(WRITER)).await.status, StatusCode::OK);
    assert_eq!(infer("plantB.cam", Some(WRITER)).await.status, StatusCode::NOT_FOUND, "another prefix is as missing");
    assert_eq!(server.get("/v2/health/ready").await.status, StatusCode::OK, "the probes are open");
    assert_eq!(server.get("/v2/models/cross").await.status, StatusCode::UNAUTHORIZED);
    server.stop().await.expect("stop");
}

fn grpc_request(sequence: &str, frame: &[f32], raw: bool) -> ModelInferRequest {
    let param = |c| InferParameter { parameter_choice: Some(c) };
    let mut input = InferInputTensor { name: "frame".into(), datatype: "FP32".into(), shape: vec![10, 10], ..Default::default() };
    let mut request = ModelInferRequest {
        model_name: "cross".into(),
        parameters: [("sequence_id".to_string(), param(ParameterChoice::StringParam(sequence.into())))].into(),
        ..Default::default()
    };
    match raw {
        true => request.raw_input_contents = vec![le(frame)],
        false => input.contents = Some(InferTensorContents { fp32_contents: frame.to_vec(), ..Default::default() }),
    }
    request.inputs = vec![input];
    request
}

fn grpc_outputs(reply: &ModelInferResponse) -> HashMap<String, Vec<f32>> {
    reply
        .outputs
        .iter()
        .zip(&reply.raw_output_contents)
        .map(|(o, raw)| {
            let values = match o.datatype.as_str() {
                "INT64" => vec![i64::from_le_bytes(raw.as_slice().try_into().expect("8 bytes")) as f32],
                _ => raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            };
            (o.name.clone(), values)
        })
        .collect()
}

#[tokio::test]
async fn grpc_unary_and_streamed_replies_equal_the_native_ones_in_order() {
    let grpc_addr = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port");
    let server = TestServer::start(expectd::server::ServerConfig { grpc_addr: Some(grpc_addr), ..config() }).await;
    let mut client = GrpcInferenceServiceClient::connect(format!("http://{grpc_addr}")).await.expect("connect");
    let reply = client.model_infer(grpc_request("g-unary", &frame(0), false)).await.expect("unary").into_inner();
    let twin = server.frame("twin-unary", "cross", None, &frame(0)).await.json();
    assert_eq!(bits(&grpc_outputs(&reply)), bits(&native(&twin)));

    // Two sequences interleaved on one stream, an error between them: every reply in order.
    let mut requests = Vec::new();
    for i in 0..6 {
        requests.push(grpc_request("g-a", &frame(i), i % 2 == 0));
        requests.push(grpc_request("g-b", &frame(i + 10), true));
    }
    requests.insert(5, grpc_request("g-a", &frame(0)[..99], true));
    let sent = requests.len();
    let mut replies = client.model_stream_infer(tokio_stream::iter(requests)).await.expect("stream").into_inner();
    let mut got = Vec::new();
    while let Some(reply) = replies.message().await.expect("a reply") {
        got.push(reply);
    }
    assert_eq!(got.len(), sent);
    assert!(
        got[5].error_message.contains("bytes of binary data") && got[5].infer_response.is_none(),
        "{:?}",
        got[5].error_message
    );
    got.remove(5);
    for (n, reply) in got.iter().enumerate() {
        let (stream, i) = if n % 2 == 0 { ("g-a", n / 2) } else { ("g-b", n / 2) };
        let response = reply.infer_response.as_ref().unwrap_or_else(|| panic!("{}", reply.error_message));
        let seq = response.parameters["seq"].parameter_choice.clone();
        assert_eq!(seq, Some(ParameterChoice::Uint64Param(i as u64)), "{stream} in order");
        let f = if stream == "g-a" { frame(i) } else { frame(i + 10) };
        let twin = server.frame(&format!("twin-{stream}"), "cross", None, &f).await.json();
        assert_eq!(bits(&grpc_outputs(response)), bits(&native(&twin)), "{stream} frame {i}");
    }
    let unknown = client.model_infer(ModelInferRequest { model_name: "nope".into(), ..grpc_request("x", &frame(0), true) }).await;
    assert_eq!(unknown.map(|_| ()).map_err(|s| s.code()), Err(tonic::Code::NotFound));
    let metrics = server.metrics().await;
    assert_eq!(metrics.get("expectd_frames_total{model=\"cross\",transport=\"grpc\"}"), Some(&13.0));
    // Each call counted and timed with the HTTP routes, its status the HTTP one of its code.
    for (rpc, status, count) in [("ModelInfer", 200, 1.0), ("ModelInfer", 404, 1.0), ("ModelStreamInfer", 200, 1.0)] {
        let key = format!(
            "expectd_http_request_duration_seconds_count{{route=\"/inference.GRPCInferenceService/{rpc}\",method=\"POST\",status=\"{status}\"}}"
        );
        assert_eq!(metrics.get(&key), Some(&count), "{key}");
    }
    server.stop().await.expect("stop");
}

/// `--grpc-addr`'s address, from the `Serving.` line.
fn grpc_addr_of(server: &ServerProcess) -> std::net::SocketAddr {
    let serving = server.logged("Serving.");
    serving[0]["fields"]["grpc"].as_str().and_then(|a| a.parse().ok()).expect("the gRPC address")
}

async fn grpc_client(addr: std::net::SocketAddr) -> Result<GrpcInferenceServiceClient<tonic::transport::Channel>, tonic::Status> {
    let connect = GrpcInferenceServiceClient::connect(format!("http://{addr}"));
    let mut client = match tokio::time::timeout(Duration::from_secs(5), connect).await {
        Ok(Ok(client)) => client,
        Ok(Err(e)) => return Err(tonic::Status::unavailable(e.to_string())),
        Err(_) => panic!("connecting took over 5 s"),
    };
    let live = tokio::time::timeout(Duration::from_secs(5), client.server_live(ServerLiveRequest {})).await;
    live.expect("a bounded call")?;
    Ok(client)
}

/// Polls the admin port's `/metrics` until `key` is `want` (5 s at most).
async fn await_metric(admin: &Http, key: &str, want: f64) -> HashMap<String, f64> {
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    loop {
        let m = admin.metrics().await;
        if m.get(key) == Some(&want) || std::time::Instant::now() > deadline {
            assert_eq!(m.get(key), Some(&want), "{key}");
            return m;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test]
async fn grpc_connections_are_capped_timed_out_authenticated_counted_and_logged() {
    const WRITER: &str = "grpc-writer-0123456789ab";
    let dir = tempfile::tempdir().expect("temp dir");
    let tokens = dir.path().join("tokens.txt");
    std::fs::write(&tokens, format!("{WRITER} read,write\n")).expect("token file");
    let tokens = tokens.to_str().expect("utf-8 path");
    let args = ["--grpc-addr", "127.0.0.1:0", "--admin-addr", "127.0.0.1:0", "--max-connections", "2", "--header-timeout", "1"];
    let server = ServerProcess::start(&[&args[..], &["--auth-tokens", tokens][..]].concat()).await;
    let (grpc, admin) = (grpc_addr_of(&server), Http::new(server.admin.expect("admin address")));
    let open = "expectd_connections{listener=\"grpc\"}";

    // The cap: the third connection is refused with a GOAWAY, counted; a closed one frees its slot.
    let mut first = grpc_client(grpc).await.expect("the first connection");
    let second = grpc_client(grpc).await.expect("the second connection");
    grpc_client(grpc).await.map(|_| ()).expect_err("past the cap");
    let m = await_metric(&admin, open, 2.0).await;
    assert!(m["expectd_connections_refused_total{listener=\"grpc\"}"] >= 1.0, "{m:?}");
    assert_eq!(m.get("expectd_connections_refused_total{listener=\"data\"}"), Some(&0.0), "the caps are apart");
    drop(second);
    await_metric(&admin, open, 1.0).await;
    let third = grpc_client(grpc).await.expect("a slot freed by a close");

    // Tokens: none is UNAUTHENTICATED, a writer's is served; each call counted and logged.
    let request = || grpc_request("g-auth", &frame(0), true);
    let denied = first.model_infer(request()).await.map(|_| ()).expect_err("no token");
    assert_eq!(denied.code(), tonic::Code::Unauthenticated, "{denied:?}");
    let with_token = |mut r: tonic::Request<ModelInferRequest>| {
        r.metadata_mut().insert("authorization", format!("Bearer {WRITER}").parse().expect("metadata"));
        r
    };
    first.model_infer(with_token(tonic::Request::new(request()))).await.expect("a writer is served");
    let unknown = ModelInferRequest { model_name: "nope".into(), ..request() };
    let missing = first.model_infer(with_token(tonic::Request::new(unknown))).await.map(|_| ()).expect_err("unknown model");
    assert_eq!(missing.code(), tonic::Code::NotFound);
    let m = admin.metrics().await;
    for (status, count) in [(200, 1.0), (401, 1.0), (404, 1.0)] {
        let key = format!(
            "expectd_http_request_duration_seconds_count{{route=\"/inference.GRPCInferenceService/ModelInfer\",method=\"POST\",status=\"{status}\"}}"
        );
        assert_eq!(m.get(&key), Some(&count), "{key}");
    }
    let rejected = server.logged("Request rejected.");
    let line = |code: &str| {
        rejected
            .iter()
            .find(|l| l["fields"]["code"] == code)
            .map(|l| l["fields"].clone())
            .unwrap_or_else(|| panic!("no {code} line"))
    };
    let (unauthorized, unknown_model) = (line("unauthorized"), line("unknown_model"));
    assert_eq!(
        (unauthorized["route"].as_str(), unauthorized["method"].as_str(), unauthorized["status"].as_u64()),
        (Some("/inference.GRPCInferenceService/ModelInfer"), Some("POST"), Some(401))
    );
    assert!(unauthorized["peer"].as_str().is_some_and(|p| p.starts_with("127.0.0.1:")), "{unauthorized}");
    assert_eq!((unknown_model["principal"].as_str(), unknown_model["stream"].as_str()), (Some("tokens.txt:1"), Some("g-auth")));
    assert!(!server.log().join("\n").contains(WRITER), "a token reached the log");

    // A connection that never sends the client's preface is closed after --header-timeout.
    drop(third);
    await_metric(&admin, open, 1.0).await;
    let mut silent = tokio::net::TcpStream::connect(grpc).await.expect("connect");
    let mut sink = [0u8; 256];
    let closed = tokio::time::timeout(Duration::from_secs(5), async {
        use tokio::io::AsyncReadExt;
        while matches!(silent.read(&mut sink).await, Ok(n) if n > 0) {}
    });
    closed.await.expect("closed within the header timeout");
    await_metric(&admin, "expectd_connections_closed_total{listener=\"grpc\",reason=\"header_timeout\"}", 1.0).await;
    await_metric(&admin, open, 1.0).await;
    drop(first);
    server.terminate().await;
}
