//! The `expectd serve` binary on bad days, as its own process on real sockets: image bombs and
//! broken pictures, values that overflow a model, reused seqs, and snapshots that are missing,
//! unwritable or corrupt.

mod server_common;

use std::io::Write;

use hyper::{Method, StatusCode};
use server_common::process::ServerProcess;
use server_common::*;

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
