//! The HTTP routes of the real server: every route, every content type, seq semantics, bad
//! input, serial order under concurrency, metrics, and the OpenAPI contract.

use std::collections::BTreeSet;

use crate::common::*;
use bytes::Bytes;
use hyper::{Method, StatusCode};
use serde_json::{json, Value};

fn binary(frame: &[f32]) -> Vec<u8> {
    frame.iter().flat_map(|v| v.to_le_bytes()).collect()
}

fn encode_image(values: &[f32], format: image::ImageFormat) -> Vec<u8> {
    let img = image::GrayImage::from_fn(10, 10, |x, y| image::Luma([(values[(y * 10 + x) as usize] * 255.0).round() as u8]));
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), format).expect("encode image");
    out
}

#[tokio::test]
async fn replies_are_the_pure_step_for_every_content_type() {
    let server = TestServer::start(config()).await;
    let model = cross();
    let frames: Vec<Vec<f32>> = (0..4).map(frame).collect();
    let want = expected_results(&model, &frames);
    for (i, f) in frames.iter().enumerate() {
        let by_json = server.frame("json", "cross", None, f).await;
        assert_eq!(by_json.status, StatusCode::OK, "{:?}", by_json.body);
        assert_eq!(by_json.headers["content-type"], "application/json");
        let j = by_json.json();
        assert_eq!(
            (j["stream"].as_str(), j["seq"].as_u64(), j["model"].as_str(), j["gap"].as_bool()),
            (Some("json"), Some(i as u64), Some("cross"), Some(false))
        );
        assert_reply_matches(&j, &want[i]);
        let by_binary =
            server.request(Method::POST, "/v1/streams/bin/frames?model=cross", Some("application/octet-stream"), binary(f)).await;
        assert_eq!(by_binary.status, StatusCode::OK);
        let b = by_binary.json();
        assert_eq!(b["seq"].as_u64(), Some(i as u64));
        assert_reply_matches(&b, &want[i]);
    }
    assert!(want[0].expectation.is_none() && want[1].expectation.is_some());

    // Images are decoded, made grey and scaled to the model's range, exactly as `expectd filter` does.
    let png = encode_image(&frames[0], image::ImageFormat::Png);
    let img = expectd::dataset::decode_image(&png, "test", expectd::dataset::ImageLimits::SERVER).expect("decode");
    let input = expectd::dataset::image_to_input(&img, model.shape(), model.range());
    let reply = server.request(Method::POST, "/v1/streams/png/frames?model=cross&seq=7", Some("image/png"), png).await;
    assert_eq!(reply.status, StatusCode::OK, "{:?}", reply.body);
    assert_eq!(reply.json()["seq"].as_u64(), Some(7));
    assert_reply_matches(&reply.json(), &expected_results(&model, &[input])[0]);
    let jpeg = encode_image(&frames[1], image::ImageFormat::Jpeg);
    let reply = server.request(Method::POST, "/v1/streams/jpeg/frames?model=cross", Some("image/jpeg; q=1"), jpeg).await;
    assert_eq!(reply.status, StatusCode::OK, "{:?}", reply.body);

    // ?fields= leaves the large arrays out.
    let reply = server
        .request(
            Method::POST,
            "/v1/streams/json/frames?fields=output,fault_score",
            Some("application/json"),
            json!({"frame": frames[0]}).to_string(),
        )
        .await;
    let r = reply.json();
    assert_eq!(reply.status, StatusCode::OK);
    assert!(r.get("expectation").is_none() && r.get("difference").is_none());
    assert!(r["output"]["probabilities"].is_array() && r["fault_score"].is_number() && r["seq"] == 4);
    server.stop().await.expect("clean stop");
}

#[tokio::test]
async fn seq_retries_replay_older_seqs_conflict_and_gaps_drop_the_expectation() {
    let server = TestServer::start(config()).await;
    assert_eq!(server.frame("s", "cross", Some(10), &frame(0)).await.status, StatusCode::OK);
    let second = server.frame("s", "cross", Some(11), &frame(1)).await;
    let retry = server.frame("s", "cross", Some(11), &frame(1)).await;
    assert_eq!(retry.status, StatusCode::OK);
    let (mut again, first) = (retry.json(), second.json());
    assert_eq!(again["replayed"].as_bool(), Some(true), "a retry is marked");
    assert!(first.get("replayed").is_none(), "a first answer is not");
    again.as_object_mut().expect("object").remove("replayed");
    assert_eq!(again, first, "a retry returns the same reply");
    assert_eq!(server.get("/v1/streams/s").await.json()["frames_seen"], 2, "a retry does not step");

    let stale = server.frame("s", "cross", Some(9), &frame(2)).await;
    assert_eq!((stale.status, stale.code().as_str()), (StatusCode::CONFLICT, "stale_seq"));

    let gap = server.frame("s", "cross", Some(20), &frame(2)).await.json();
    assert_eq!((gap["gap"].as_bool(), gap["seq"].as_u64()), (Some(true), Some(20)));
    assert!(gap["expectation"].is_null() && gap["difference"].is_null());
    let after = server.frame("s", "cross", None, &frame(3)).await.json();
    assert_eq!((after["gap"].as_bool(), after["seq"].as_u64()), (Some(false), Some(21)));
    assert!(after["expectation"].is_array());

    // A stream is bound to its first model until deleted.
    let (_, input, role) = cross().into_parts();
    let other = expectd::filter::Model::new("cross2", input, role).expect("model");
    let dir = tempfile::tempdir().expect("temp dir");
    let file = expectd::modelfile::ModelFile { kind: expectd::modelfile::ModelKind::Cross, model: other };
    expectd::modelfile::save(&file, &dir.path().join("cross2.model")).expect("save");
    server.stop().await.expect("stop");
    let server = TestServer::start(expectd::server::ServerConfig { models_dir: Some(dir.path().into()), ..config() }).await;
    let names: Vec<String> = server.get("/v1/models").await.json()["models"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|m| m["name"].as_str().map(String::from))
        .collect();
    let builtin: Vec<&str> = expectd::builtin::BUILTIN.iter().map(|b| b.file.trim_end_matches(".model")).collect();
    assert!(names.iter().any(|n| n == "cross2"), "{names:?}");
    assert!(builtin.iter().all(|b| names.iter().any(|n| n == b)), "{names:?} misses a built-in");
    assert_eq!(server.frame("t", "cross", None, &frame(0)).await.status, StatusCode::OK);
    let conflict = server.frame("t", "cross2", None, &frame(1)).await;
    assert_eq!((conflict.status, conflict.code().as_str()), (StatusCode::CONFLICT, "model_conflict"));
    assert_eq!(server.request(Method::DELETE, "/v1/streams/t", None, Bytes::new()).await.status, StatusCode::NO_CONTENT);
    assert_eq!(server.request(Method::DELETE, "/v1/streams/t", None, Bytes::new()).await.code(), "stream_not_found");
    let rebound = server.frame("t", "cross2", None, &frame(1)).await.json();
    assert_eq!((rebound["model"].as_str(), rebound["seq"].as_u64()), (Some("cross2"), Some(0)));
    server.stop().await.expect("stop");
}

/// One bad request: its path, content type and body, and the status and code it must get.
struct Bad {
    path: &'static str,
    content_type: Option<&'static str>,
    body: Vec<u8>,
    status: StatusCode,
    code: &'static str,
}

fn bad(
    path: &'static str,
    content_type: Option<&'static str>,
    body: impl Into<Vec<u8>>,
    status: StatusCode,
    code: &'static str,
) -> Bad {
    Bad { path, content_type, body: body.into(), status, code }
}

#[tokio::test]
async fn bad_input_gets_a_stable_code_and_leaves_the_stream_as_it_was() {
    let max_body = 4096;
    let server = TestServer::start(expectd::server::ServerConfig { max_body, ..config() }).await;
    let model = cross();
    let good = |i| json!({"model": "cross", "frame": frame(i)}).to_string().into_bytes();
    let json_ct = Some("application/json");
    let bin_ct = Some("application/octet-stream");
    let mut nan = binary(&frame(1));
    nan[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
    let infinite = format!("{{\"model\":\"cross\",\"frame\":[1e39{}]}}", ",0.5".repeat(99));
    let frames_path = "/v1/streams/victim/frames";
    let cases = [
        bad(
            frames_path,
            json_ct,
            json!({"model": "cross", "frame": vec![0.5; 99]}).to_string(),
            StatusCode::BAD_REQUEST,
            "shape_mismatch",
        ),
        bad("/v1/streams/victim/frames?model=cross", bin_ct, binary(&[0.5; 101]), StatusCode::BAD_REQUEST, "shape_mismatch"),
        bad("/v1/streams/victim/frames?model=cross", bin_ct, vec![0u8; 401], StatusCode::BAD_REQUEST, "shape_mismatch"),
        bad("/v1/streams/victim/frames?model=cross", bin_ct, nan, StatusCode::BAD_REQUEST, "not_finite"),
        bad(frames_path, json_ct, infinite, StatusCode::BAD_REQUEST, "not_finite"),
        bad(frames_path, json_ct, "{\"model\":\"cross\",\"frame\":[0.5,", StatusCode::BAD_REQUEST, "malformed_json"),
        bad(frames_path, json_ct, "{\"model\":\"cross\",\"frame\":[\"a\"]}", StatusCode::BAD_REQUEST, "malformed_json"),
        bad(frames_path, json_ct, "{\"model\":\"cross\",\"frame\":[NaN]}", StatusCode::BAD_REQUEST, "malformed_json"),
        bad(
            frames_path,
            json_ct,
            json!({"model": "nope", "frame": frame(1)}).to_string(),
            StatusCode::NOT_FOUND,
            "unknown_model",
        ),
        bad(frames_path, Some("text/plain"), good(1), StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type"),
        bad(frames_path, None, good(1), StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type"),
        bad(
            "/v1/streams/victim/frames?model=cross",
            Some("image/png"),
            b"\x89PNG not really".to_vec(),
            StatusCode::BAD_REQUEST,
            "bad_image",
        ),
        bad(frames_path, json_ct, vec![b' '; max_body + 1], StatusCode::PAYLOAD_TOO_LARGE, "body_too_large"),
        bad("/v1/streams/victim/frames?seq=-1", bin_ct, binary(&frame(1)), StatusCode::BAD_REQUEST, "bad_query"),
        bad("/v1/streams/victim/frames?fields=everything", json_ct, good(1), StatusCode::BAD_REQUEST, "bad_query"),
        bad("/v1/streams/vic%20tim/frames", json_ct, good(1), StatusCode::BAD_REQUEST, "bad_stream_name"),
        bad("/v1/streams/vic%2Ftim/frames", json_ct, good(1), StatusCode::BAD_REQUEST, "bad_stream_name"),
        bad("/v1/streams/%FF/frames", json_ct, good(1), StatusCode::BAD_REQUEST, "bad_path"),
        bad(
            frames_path,
            json_ct,
            json!({"frame": frame(1), "model": "cross", "seq": 0}).to_string(),
            StatusCode::CONFLICT,
            "stale_seq",
        ),
    ];
    let long_name = format!("/v1/streams/{}/frames", "x".repeat(129));
    let new_stream_without_model = server.post_json("/v1/streams/fresh/frames", &json!({"frame": frame(0)})).await;
    assert_eq!(
        (new_stream_without_model.status, new_stream_without_model.code().as_str()),
        (StatusCode::BAD_REQUEST, "model_required")
    );
    let too_long = server.request(Method::POST, &long_name, json_ct, good(0)).await;
    assert_eq!(too_long.code(), "bad_stream_name");

    // The victim gets frame 0, then every bad case, then frame 1 and 2; a twin gets only the good ones.
    assert_eq!(server.request(Method::POST, frames_path, json_ct, good(0)).await.status, StatusCode::OK);
    assert_eq!(
        server
            .request(
                Method::POST,
                "/v1/streams/victim/frames",
                json_ct,
                json!({"model":"cross","frame":frame(1),"seq":1}).to_string()
            )
            .await
            .status,
        StatusCode::OK
    );
    let summary = server.get("/v1/streams/victim").await.json();
    for case in &cases {
        let reply = server.request(Method::POST, case.path, case.content_type, case.body.clone()).await;
        assert_eq!(
            (reply.status, reply.code().as_str()),
            (case.status, case.code),
            "{} {:?}: {:?}",
            case.path,
            case.content_type,
            reply.body
        );
        assert!(reply.json()["error"]["message"].as_str().is_some_and(|m| !m.is_empty()));
        assert_eq!(server.get("/v1/streams/victim").await.json(), summary, "after {}", case.code);
    }
    let next = server.request(Method::POST, frames_path, json_ct, good(2)).await.json();
    let want = expected_results(&model, &[frame(0), frame(1), frame(2)]);
    assert_reply_matches(&next, &want[2]);
    assert_eq!(next["seq"], 2);
    assert!(server.get("/v1/streams/fresh").await.status == StatusCode::NOT_FOUND, "a rejected first frame creates no stream");

    // The rejections are counted by reason.
    let metrics = server.metrics().await;
    assert_eq!(metrics.get("expectd_frames_rejected_total{reason=\"shape_mismatch\"}"), Some(&3.0));
    assert_eq!(metrics.get("expectd_frames_rejected_total{reason=\"body_too_large\"}"), Some(&1.0));
    server.stop().await.expect("stop");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_posts_to_one_stream_are_stepped_one_at_a_time() {
    let server = std::sync::Arc::new(TestServer::start(config()).await);
    let posts = 8;
    let per_task = 20;
    let tasks: Vec<_> = (0..posts)
        .map(|t| {
            let server = server.clone();
            tokio::spawn(async move {
                let mut replies = Vec::new();
                for i in 0..per_task {
                    let index = t * per_task + i;
                    let reply = server.frame("busy", "cross", None, &frame(index)).await;
                    assert_eq!(reply.status, StatusCode::OK);
                    replies.push((index, reply.json()));
                }
                replies
            })
        })
        .collect();
    let mut by_seq: Vec<(u64, usize, Value)> = Vec::new();
    for task in tasks {
        for (index, reply) in task.await.expect("task") {
            by_seq.push((reply["seq"].as_u64().expect("seq"), index, reply));
        }
    }
    by_seq.sort_by_key(|(seq, _, _)| *seq);
    let seqs: Vec<u64> = by_seq.iter().map(|(s, _, _)| *s).collect();
    assert_eq!(seqs, (0..(posts * per_task) as u64).collect::<Vec<_>>(), "each frame got its own seq");
    // Stepping the frames one at a time in seq order gives exactly the replies.
    let frames: Vec<Vec<f32>> = by_seq.iter().map(|(_, index, _)| frame(*index)).collect();
    for ((_, _, reply), want) in by_seq.iter().zip(expected_results(&cross(), &frames)) {
        assert_reply_matches(reply, &want);
    }
}

#[tokio::test]
async fn summaries_pages_views_models_health_and_metrics() {
    let server = TestServer::start(config()).await;
    for name in ["e", "a", "d", "c", "b"] {
        assert_eq!(server.frame(name, "cross", Some(3), &frame(0)).await.status, StatusCode::OK);
    }
    server.frame("a", "cross", None, &frame(1)).await;
    let a = server.get("/v1/streams/a").await.json();
    assert_eq!((a["model"].as_str(), a["last_seq"].as_u64(), a["frames_seen"].as_u64()), (Some("cross"), Some(4), Some(2)));
    assert!(a["last_seen_unix_ms"].as_u64().is_some_and(|t| t > 1_600_000_000_000) && a["last_fault_score"].is_number());
    assert_eq!(server.get("/v1/streams/zz").await.code(), "stream_not_found");

    let mut seen = Vec::new();
    let mut path = "/v1/streams?limit=2".to_string();
    loop {
        let page = server.get(&path).await.json();
        seen.extend(page["streams"].as_array().into_iter().flatten().filter_map(|s| s["stream"].as_str().map(String::from)));
        match page["next"].as_str() {
            Some(next) => path = format!("/v1/streams?limit=2&after={next}"),
            None => break,
        }
    }
    assert_eq!(seen, ["a", "b", "c", "d", "e"]);
    assert_eq!(server.get("/v1/streams?limit=0").await.code(), "bad_query");

    for layer in ["input", "expectation", "difference", "filtered"] {
        let view = server.get(&format!("/v1/streams/a/view.png?layer={layer}")).await;
        assert_eq!((view.status, &view.headers["content-type"]), (StatusCode::OK, &"image/png".parse().expect("header")));
        let img = image::load_from_memory(&view.body).expect("a PNG");
        assert_eq!((img.width(), img.height()), (320, 320));
    }
    let input = image::load_from_memory(&server.get("/v1/streams/a/view.png").await.body).expect("png").to_luma8();
    assert_eq!(input.get_pixel(0, 0).0[0], (frame(1)[0] * 255.0).round() as u8, "the input map shows the last frame");
    assert_eq!(server.get("/v1/streams/b/view.png?layer=expectation").await.code(), "layer_unavailable");
    assert_eq!(server.get("/v1/streams/a/view.png?layer=weights").await.code(), "bad_query");

    let models = server.get("/v1/models").await.json();
    let cross = &models["models"][0];
    assert_eq!(
        (cross["name"].as_str(), cross["kind"].as_str(), cross["role"].as_str()),
        (Some("cross"), Some("cross"), Some("observe"))
    );
    assert_eq!((cross["input"]["rows"].as_u64(), cross["input"]["cols"].as_u64()), (Some(10), Some(10)));
    assert_eq!(cross["version"].as_str().map(str::len), Some(8));
    assert_eq!(server.get("/healthz").await.status, StatusCode::OK);
    assert_eq!(server.get("/readyz").await.json()["status"], "ready");

    let before = server.metrics().await;
    for i in 0..3 {
        server.frame("m", "cross", None, &frame(i)).await;
    }
    server.frame("m", "cross", Some(2), &frame(2)).await; // a replay is not a new frame
    let after = server.metrics().await;
    let get = |m: &std::collections::HashMap<String, f64>, k: &str| m.get(k).copied().unwrap_or(0.0);
    let frames = "expectd_frames_total{model=\"cross\",transport=\"http\"}";
    assert_eq!(get(&after, frames) - get(&before, frames), 3.0);
    let count =
        "expectd_http_request_duration_seconds_count{route=\"/v1/streams/{stream}/frames\",method=\"POST\",status=\"200\"}";
    assert_eq!(get(&after, count) - get(&before, count), 4.0);
    assert_eq!(get(&after, "expectd_active_streams"), 6.0);
    assert!(after.keys().all(|k| !k.contains("stream=\"")), "no metric is labelled by stream name");
    server.stop().await.expect("stop");
}

#[tokio::test]
async fn an_overloaded_stream_answers_503_with_retry_after() {
    let mut config = config();
    config.store.max_pending = 0;
    let server = TestServer::start(config).await;
    // No frame may wait for a stream: a new stream's first frame needs no wait, the next does.
    assert_eq!(server.frame("s", "cross", None, &frame(0)).await.status, StatusCode::OK);
    let reply = server.frame("s", "cross", None, &frame(1)).await;
    assert_eq!((reply.status, reply.code().as_str()), (StatusCode::SERVICE_UNAVAILABLE, "overloaded"));
    assert_eq!(reply.headers.get("retry-after").and_then(|v| v.to_str().ok()), Some("1"));
    assert_eq!(server.get("/v1/streams/s").await.json()["frames_seen"], 1);
}

/// Every operation in `proto/openapi.yaml` is served, and nothing else is.
#[tokio::test]
async fn the_openapi_contract_matches_the_router() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/proto/openapi.yaml")).expect("openapi.yaml");
    let spec: serde_yaml::Value = serde_yaml::from_str(&text).expect("valid YAML");
    assert!(spec["openapi"].as_str().is_some_and(|v| v.starts_with("3.")));
    let paths = spec["paths"].as_mapping().expect("paths");
    let server = TestServer::start(config()).await;
    server.frame("s", "cross", None, &frame(0)).await;
    let version = server.get("/v1/models").await.json()["models"][0]["version"].as_str().expect("version").to_string();
    let mut documented = BTreeSet::new();
    for (path, operations) in paths {
        let path = path.as_str().expect("path");
        for (method, _) in operations.as_mapping().expect("operations") {
            let method = method.as_str().expect("method").to_uppercase();
            documented.insert((method.clone(), path.to_string()));
            let concrete = path.replace("{stream}", "s").replace("{model}", "cross").replace("{version}", &version);
            // An event stream does not end: only its head is read.
            let (status, code) = match path.ends_with("/events") {
                true => (crate::events::Events::open(server.addr, &concrete, &[]).await.status, String::new()),
                false => {
                    let reply = server.request(method.parse().expect("method"), &concrete, None, Bytes::new()).await;
                    (reply.status, reply.code())
                }
            };
            assert!(!["not_found", "method_not_allowed"].contains(&code.as_str()), "{method} {path} is not served: {code}");
            let documented_statuses = operations[method.to_lowercase().as_str()]["responses"].as_mapping().expect("responses");
            assert!(
                documented_statuses.keys().any(|k| k.as_str() == Some(status.as_str())),
                "{method} {path} answered {status} which is not documented"
            );
        }
    }
    assert_eq!(documented.len(), 21);

    // A real reply, summary and error have exactly the documented members.
    let members = |schema: &serde_yaml::Value| -> BTreeSet<String> {
        schema["properties"].as_mapping().into_iter().flatten().filter_map(|(k, _)| k.as_str().map(String::from)).collect()
    };
    let keys = |v: &Value| -> BTreeSet<String> { v.as_object().into_iter().flatten().map(|(k, _)| k.clone()).collect() };
    let schemas = &spec["components"]["schemas"];
    let stepped = server.frame("s", "cross", None, &frame(1)).await.json();
    // A retry's reply is the only one marked `replayed`.
    let reply = server.frame("s", "cross", stepped["seq"].as_u64(), &frame(1)).await.json();
    // `statistic` is sent only by unlabelled trace models; no built-in model is one.
    let only_unlabelled = BTreeSet::from(["statistic".to_string()]);
    assert_eq!(keys(&reply), &members(&schemas["FrameReply"]) - &only_unlabelled);
    assert_eq!(keys(&stepped), &keys(&reply) - &BTreeSet::from(["replayed".to_string()]));
    assert_eq!(keys(&server.get("/v1/streams/s").await.json()), members(&schemas["StreamSummary"]));
    assert_eq!(keys(&server.get("/v1/models").await.json()["models"][0]), members(&schemas["Model"]));
    for file in ["frame_request", "frame_reply", "error"] {
        let path = format!("{}/proto/schemas/{file}.schema.json", env!("CARGO_MANIFEST_DIR"));
        let schema: Value = serde_json::from_str(&std::fs::read_to_string(&path).expect("schema file")).expect("valid JSON");
        if file == "frame_reply" {
            let documented: BTreeSet<String> =
                schema["properties"].as_object().into_iter().flatten().map(|(k, _)| k.clone()).collect();
            assert_eq!(keys(&reply), &documented - &only_unlabelled);
        }
    }
    for (method, path) in
        [("GET", "/v1/stream"), ("GET", "/v1/streams/s/frame"), ("POST", "/v1/models"), ("PUT", "/v1/streams/s")]
    {
        let reply = server.request(method.parse().expect("method"), path, None, Bytes::new()).await;
        assert!(
            ["not_found", "method_not_allowed"].contains(&reply.code().as_str()),
            "{method} {path} answered {}",
            reply.status
        );
    }
    let codes: Vec<&str> = spec["components"]["schemas"]["Error"]["properties"]["error"]["properties"]["code"]["enum"]
        .as_sequence()
        .expect("error codes")
        .iter()
        .filter_map(|c| c.as_str())
        .collect();
    for code in [
        "shape_mismatch",
        "not_finite",
        "malformed_json",
        "unknown_model",
        "unsupported_media_type",
        "bad_image",
        "body_too_large",
        "bad_stream_name",
        "stale_seq",
        "model_conflict",
        "overloaded",
    ] {
        assert!(codes.contains(&code), "{code} is not documented");
    }
}

/// Whatever models are built in, each answers with an output named by its readout.
#[tokio::test]
async fn every_builtin_model_answers_with_its_readout() {
    use expectd::filter::{Readout, Role};
    let server = TestServer::start(config()).await;
    for model in expectd::builtin::builtin_models().expect("built-in models").into_iter().map(|f| f.model) {
        let n = model.shape().len();
        let values: Vec<f32> =
            (0..n).map(|i| model.range().low + (model.range().high - model.range().low) * ((i * 7) % 13) as f32 / 12.0).collect();
        let stream = format!("generic-{}", model.name());
        for seq in 0..2 {
            let reply = server.frame(&stream, model.name(), Some(seq), &values).await;
            assert_eq!(reply.status, StatusCode::OK, "{}: {:?}", model.name(), reply.body);
            let r = reply.json();
            let output = &r["output"];
            match (model.task().map(|t| &t.readout), model.role()) {
                (Some(Readout::Classes { labels }), _) => {
                    assert!(output["label"].as_str().is_some_and(|l| labels.iter().any(|x| x == l)), "{output}");
                }
                (Some(Readout::Gaussian { axes }), _) => {
                    for axis in axes {
                        assert!(output[axis.name.as_str()].is_number(), "{} lacks {}: {output}", model.name(), axis.name);
                    }
                    assert!(output["units"].is_array());
                }
                (None, Role::Emphasize(e)) if e.detector().is_some() => {
                    assert!(output["fault"].is_boolean(), "{output}");
                }
                _ => {}
            }
            assert!(r["fault_score"].as_f64().is_some_and(|s| (0.0..=1.0).contains(&s)));
        }
        let view = server.get(&format!("/v1/streams/{stream}/view.png?layer=filtered")).await;
        assert_eq!(view.status, StatusCode::OK, "{}", model.name());
    }
}
