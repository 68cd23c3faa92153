//! The `expectd serve` binary on bad days, as its own process on real sockets: image bombs and
//! broken pictures, values that overflow a model, reused seqs, and snapshots that are missing,
//! unwritable or corrupt.

use std::io::Write;

use crate::common::process::{self, ServerProcess};
use crate::common::*;
use hyper::{Method, StatusCode};

/// A grey PNG of `side` × `side` zeros: 400 megapixels at 20000, in about 2 MB.
fn zeros_png(side: u32) -> Vec<u8> {
    let mut out = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut out, side, side);
        encoder.set_color(png::ColorType::Grayscale);
        encoder.set_depth(png::BitDepth::Eight);
        encoder.set_compression(png::Compression::Fastest);
        let mut writer = encoder.write_header().expect("png header");
        let mut stream = writer.stream_writer().expect("png stream");
        let row = vec![0u8; side as usize];
        for _ in 0..side {
            stream.write_all(&row).expect("png row");
        }
        stream.finish().expect("png end");
    }
    out
}

fn encode(image: &image::GrayImage, format: image::ImageFormat) -> Vec<u8> {
    let mut out = Vec::new();
    image.write_to(&mut std::io::Cursor::new(&mut out), format).expect("encode");
    out
}

const MB: u64 = 1 << 20;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn image_bombs_are_refused_from_their_header_and_memory_stays_flat() {
    let bomb = bytes::Bytes::from(zeros_png(20_000));
    let max_body = (4 * MB).to_string();
    let server = ServerProcess::start(&["--max-body", &max_body]).await;
    let path = "/v1/streams/cam/frames?model=lane";
    let before = server.peak_rss();
    let replies =
        futures_util::future::join_all((0..4).map(|_| server.request(Method::POST, path, Some("image/png"), bomb.clone()))).await;
    for reply in &replies {
        assert_eq!((reply.status, reply.code().as_str()), (StatusCode::PAYLOAD_TOO_LARGE, "image_too_large"), "{:?}", reply.body);
        assert!(reply.json()["error"]["message"].as_str().is_some_and(|m| m.contains("20000x20000")), "{:?}", reply.body);
    }
    let peak = server.peak_rss();
    println!("peak RSS: {} MB before the bombs, {} MB after four at once", before / MB, peak / MB);
    assert!(peak < 300 * MB, "peak RSS {} MB", peak / MB);
    assert_eq!(server.get("/v1/streams/cam").await.status, StatusCode::NOT_FOUND, "no stream was made");

    // Up to the pixel budget a picture is served as before.
    let road = image::GrayImage::from_fn(640, 360, |x, y| image::Luma([((x * 3 + y * 5) % 256) as u8]));
    let reply = server.request(Method::POST, path, Some("image/png"), encode(&road, image::ImageFormat::Png)).await;
    assert_eq!(reply.status, StatusCode::OK, "{:?}", reply.body);
    let small_budget = ServerProcess::start(&["--max-image-pixels", "10000"]).await;
    let reply = small_budget.request(Method::POST, path, Some("image/png"), encode(&road, image::ImageFormat::Png)).await;
    assert_eq!(reply.code(), "image_too_large");
}

#[tokio::test]
async fn half_a_jpeg_and_a_png_with_a_bad_checksum_are_bad_images() {
    let server = ServerProcess::start(&[]).await;
    let picture = image::GrayImage::from_fn(64, 64, |x, y| image::Luma([((x * 7 + y * 3) % 256) as u8]));
    let jpeg = encode(&picture, image::ImageFormat::Jpeg);
    let png = encode(&picture, image::ImageFormat::Png);
    let mut bad_crc = png.clone();
    // The last byte is IEND's checksum, after the picture, where a lenient decoder stops reading.
    *bad_crc.last_mut().expect("bytes") ^= 0xff;
    let path = "/v1/streams/cam/frames?model=cross";
    let cases = [
        ("image/jpeg", jpeg[..jpeg.len() / 2].to_vec()),
        ("image/png", bad_crc),
        ("image/png", png[..png.len() - 12].to_vec()),
        ("image/jpeg", b"\xff\xd8\xff\xe0 not a picture".to_vec()),
    ];
    for (content_type, body) in cases {
        let reply = server.request(Method::POST, path, Some(content_type), body).await;
        assert_eq!((reply.status, reply.code().as_str()), (StatusCode::BAD_REQUEST, "bad_image"), "{:?}", reply.body);
    }
    assert_eq!(server.get("/v1/streams/cam").await.status, StatusCode::NOT_FOUND);
    for (content_type, body) in [("image/jpeg", jpeg), ("image/png", png)] {
        assert_eq!(server.request(Method::POST, path, Some(content_type), body).await.status, StatusCode::OK);
    }
}

#[tokio::test]
async fn the_stream_names_dot_and_dot_dot_are_refused() {
    let server = ServerProcess::start(&[]).await;
    for name in [".", "..", "%2E", "%2E%2E"] {
        let reply = server.frame(name, "cross", None, &frame(0)).await;
        assert_eq!((reply.status, reply.code().as_str()), (StatusCode::BAD_REQUEST, "bad_stream_name"), "{name}");
    }
    assert_eq!(server.frame("...", "cross", None, &frame(0)).await.status, StatusCode::OK, "three dots are a name");
    assert_eq!(server.frame(".hidden", "cross", None, &frame(0)).await.status, StatusCode::OK);
}

fn lane_frame(i: usize) -> Vec<f32> {
    (0..960).map(|j| (((i * 13 + j * 7) % 200) as f32 / 100.0) - 1.0).collect()
}

fn files_in(dir: &std::path::Path) -> Vec<String> {
    let mut names: Vec<String> =
        std::fs::read_dir(dir).expect("dir").map(|e| e.expect("entry").file_name().to_string_lossy().into_owned()).collect();
    names.sort();
    names
}

async fn wait_for(what: &str, mut done: impl AsyncFnMut() -> bool) {
    for _ in 0..100 {
        if done().await {
            return;
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    panic!("timed out waiting for {what}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn snapshot_failures_are_counted_fail_readiness_and_leave_no_temp_file() {
    let dir = tempfile::tempdir().expect("temp dir");
    // A folder that does not exist is refused on start, not found out at shutdown.
    let missing = dir.path().join("missing").join("state.snap");
    let exit = process::refused(&["--snapshot", missing.to_str().expect("path")]).await;
    assert!(!exit.status.success() && exit.log.contains("missing/state.snap"), "{}", exit.log);

    // Files the server writes may grow to 32 KiB (sh's ulimit -f counts 512-byte blocks), so
    // a snapshot with a few lane streams fails as on a full disk.
    let path = dir.path().join("state.snap");
    let args = ["--snapshot", path.to_str().expect("path"), "--snapshot-every", "1"];
    let server = ServerProcess::start_in_shell("trap '' XFSZ; ulimit -f 64", &args).await;
    assert_eq!(server.frame("small", "cross", None, &frame(0)).await.status, StatusCode::OK);
    wait_for("a snapshot", async || server.metrics().await.get("expectd_snapshots_total{result=\"ok\"}") >= Some(&1.0)).await;
    let last_success = server.metrics().await["expectd_snapshot_last_success_timestamp_seconds"];
    assert!(last_success > 1.6e9, "{last_success}");
    for i in 0..12 {
        assert_eq!(server.frame(&format!("lane{i}"), "lane", None, &lane_frame(i)).await.status, StatusCode::OK);
    }
    wait_for("readiness to fail", async || server.get("/readyz").await.status == StatusCode::SERVICE_UNAVAILABLE).await;
    let ready = server.get("/readyz").await;
    assert!(ready.json()["error"]["message"].as_str().is_some_and(|m| m.contains("snapshot")), "{:?}", ready.body);
    let metrics = server.metrics().await;
    assert!(metrics["expectd_snapshots_total{result=\"error\"}"] >= 3.0);
    assert_eq!(metrics["expectd_snapshot_last_success_timestamp_seconds"], last_success);
    assert_eq!(files_in(dir.path()), ["state.snap"], "no partial temp file is left");
    assert!(server.log().iter().any(|l| l.contains("Snapshot failed.") && l.contains("in_a_row")));

    // Once a snapshot fits again, the server is ready again.
    for i in 0..12 {
        let deleted = server.request(Method::DELETE, &format!("/v1/streams/lane{i}"), None, bytes::Bytes::new()).await;
        assert_eq!(deleted.status, StatusCode::NO_CONTENT);
    }
    wait_for("readiness to return", async || server.get("/readyz").await.status == StatusCode::OK).await;
    assert_eq!(server.terminate().await.status.code(), Some(0));
    assert_eq!(files_in(dir.path()), ["state.snap", "state.snap.prev"]);
}

/// Runs a server on `path` that posts `frames` frames to stream `s`, and stops it.
async fn snapshot_with(path: &std::path::Path, frames: usize) {
    let server = ServerProcess::start(&["--snapshot", path.to_str().expect("path"), "--snapshot-every", "0"]).await;
    for i in 0..frames {
        assert_eq!(server.frame("s", "cross", None, &frame(i)).await.status, StatusCode::OK);
    }
    assert!(server.terminate().await.status.success());
}

#[tokio::test]
async fn a_corrupt_snapshot_falls_back_to_the_generation_before_or_is_moved_aside_on_request() {
    let dir = tempfile::tempdir().expect("temp dir");
    // The target's own name ends in .tmp: its temp file is another name.
    let path = dir.path().join("state.tmp");
    let arg = path.to_str().expect("path");
    snapshot_with(&path, 2).await;
    snapshot_with(&path, 3).await; // the stream now has 5 frames; the generation before, 2
    assert_eq!(files_in(dir.path()), ["state.tmp", "state.tmp.prev"]);

    // The newest says its first record is 4 GiB long: refused before allocating, and the
    // generation before is loaded instead.
    let mut newest = std::fs::read(&path).expect("read");
    newest[10..14].copy_from_slice(&u32::MAX.to_le_bytes());
    std::fs::write(&path, &newest).expect("write");
    let server = ServerProcess::start(&["--snapshot", arg]).await;
    assert_eq!(server.get("/v1/streams/s").await.json()["frames_seen"], 2);
    assert!(server.peak_rss() < 200 * MB, "peak RSS {} MB", server.peak_rss() / MB);
    let log = server.log().join("\n");
    assert!(log.contains("moved aside") && log.contains("4294967295 bytes"), "{log}");
    assert!(server.terminate().await.status.success());
    let names = files_in(dir.path());
    assert!(names.len() == 3 && names[1].starts_with("state.tmp.corrupt-"), "{names:?}");

    // Trailing bytes make a snapshot invalid; with both generations invalid the server refuses
    // to start, naming each file, and starts empty only when told to.
    for file in [path.clone(), dir.path().join("state.tmp.prev")] {
        let mut bytes = std::fs::read(&file).expect("read");
        bytes.extend_from_slice(b"trailing");
        std::fs::write(&file, bytes).expect("write");
    }
    let exit = process::refused(&["--snapshot", arg]).await;
    assert_eq!(exit.status.code(), Some(1));
    for named in ["state.tmp is corrupt", "state.tmp.prev is corrupt", "after the end marker", "--snapshot-recover empty"] {
        assert!(exit.log.contains(named), "{named} not in {}", exit.log);
    }
    let server = ServerProcess::start(&["--snapshot", arg, "--snapshot-recover", "empty"]).await;
    assert_eq!(server.get("/readyz").await.json()["streams"], 0);
    assert_eq!(server.get("/v1/streams/s").await.status, StatusCode::NOT_FOUND);
    let names = files_in(dir.path());
    assert_eq!(names.iter().filter(|n| n.contains(".corrupt-")).count(), 3, "{names:?}");
    assert!(server.terminate().await.status.success());
}

/// A wafer trace (140 values) within `[low, high]`.
fn wafer_frame(i: usize, (low, high): (f32, f32)) -> Vec<f32> {
    (0..140).map(|j| low + (high - low) * ((i * 11 + j * 5) % 40) as f32 / 40.0).collect()
}

/// A model's input range, as `GET /v1/models` gives it.
async fn input_range(server: &Http, model: &str) -> (f32, f32) {
    let models = server.get("/v1/models").await.json();
    let range =
        models["models"].as_array().and_then(|m| m.iter().find(|m| m["name"] == model)).map(|m| m["input"]["range"].clone());
    let bound = |i: usize| range.as_ref().and_then(|r| r[i].as_f64()).expect("a range") as f32;
    (bound(0), bound(1))
}

#[tokio::test]
async fn a_frame_that_overflows_its_model_is_refused_and_the_stream_is_not_poisoned() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("state.snap");
    let args = ["--snapshot", path.to_str().expect("path"), "--snapshot-every", "0"];
    let server = ServerProcess::start(&args).await;
    let range = input_range(&server, "wafer").await;
    assert_eq!(server.frame("w", "wafer", None, &wafer_frame(0, range)).await.status, StatusCode::OK);
    let summary = |s: serde_json::Value| (s["last_seq"].clone(), s["frames_seen"].clone(), s["last_fault_score"].clone());
    let before = summary(server.get("/v1/streams/w").await.json());

    // 140 values of 1e38 are finite, but overflow the network's sums.
    let huge = vec![1e38_f32; 140];
    for name in ["w", "fresh"] {
        let reply = server.frame(name, "wafer", None, &huge).await;
        assert_eq!(
            (reply.status, reply.code().as_str()),
            (StatusCode::UNPROCESSABLE_ENTITY, "not_finite_result"),
            "{:?}",
            reply.body
        );
        let message = reply.json()["error"]["message"].as_str().unwrap_or("").to_string();
        assert!(message.contains(&format!("wafer expects values in [{}, {}]", range.0, range.1)), "{message}");
    }
    assert_eq!(summary(server.get("/v1/streams/w").await.json()), before, "the stream is as it was");
    assert_eq!(server.get("/v1/streams/fresh").await.status, StatusCode::NOT_FOUND, "no stream was made");

    for i in 1..=50 {
        let reply = server.frame("w", "wafer", None, &wafer_frame(i, range)).await;
        assert_eq!(reply.status, StatusCode::OK);
        let score = reply.json()["fault_score"].as_f64();
        assert!(score.is_some_and(|s| (0.0..=1.0).contains(&s)), "frame {i}: fault_score {score:?}");
    }
    assert!(server.terminate().await.status.success());

    // The stream survives a restart whole.
    let server = ServerProcess::start(&args).await;
    assert_eq!(server.get("/v1/streams/w").await.json()["frames_seen"], 51);
    let log = server.log().join("\n");
    assert!(log.contains("\"dropped\":0"), "{log}");
}

#[tokio::test]
async fn the_same_seq_with_another_frame_is_refused_and_a_retry_is_marked_replayed() {
    let server = ServerProcess::start(&[]).await;
    let path = "/v1/streams/cam/frames?model=cross&seq=2";
    let binary = |f: &[f32]| f.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>();
    // The README's order: seq 1, a frame without seq (so seq 2), then seq 2 again.
    assert_eq!(server.frame("cam", "cross", Some(1), &frame(0)).await.status, StatusCode::OK);
    let second = server.frame("cam", "cross", None, &frame(1)).await;
    assert_eq!((second.status, &second.json()["seq"]), (StatusCode::OK, &serde_json::json!(2)));
    assert_eq!(second.json().get("replayed"), None, "a stepped frame is not marked");

    let reused = server.request(Method::POST, path, Some("application/octet-stream"), binary(&frame(2))).await;
    assert_eq!((reused.status, reused.code().as_str()), (StatusCode::CONFLICT, "seq_reused"), "{:?}", reused.body);
    let retry = server.request(Method::POST, path, Some("application/octet-stream"), binary(&frame(1))).await;
    assert_eq!(retry.status, StatusCode::OK);
    let (mut retried, mut first) = (retry.json(), second.json());
    assert_eq!(retried["replayed"], true);
    retried.as_object_mut().expect("object").remove("replayed");
    first.as_object_mut().expect("object").remove("replayed");
    assert_eq!(retried, first, "a retry is the earlier reply");
    assert_eq!(server.get("/v1/streams/cam").await.json()["frames_seen"], 2, "neither stepped");
    assert_eq!(server.frame("cam", "cross", Some(3), &frame(2)).await.status, StatusCode::OK);
}
