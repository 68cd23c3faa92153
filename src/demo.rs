//! `expectd demo`: the server with generated streams already flowing, so the page at `/` has
//! something to show: a lane stream with every distractor (cars, extra markings, reflections,
//! shadows), a hands stream (both hands, the body and the head moving) and a wafer run with the
//! chamber's drift and its faults. The frames go through the server's own HTTP route, as a
//! client's would, from inside the process.

use std::net::SocketAddr;
use std::time::Duration;

use bytes::Bytes;
use http_body_util::{BodyExt, Full};
use hyper_util::client::legacy::{connect::HttpConnector, Client};
use hyper_util::rt::TokioExecutor;
use tokio::net::TcpListener;
use tracing::{info, warn};

use crate::server::{self, ServerConfig, ServerError};
use crate::tasks::hand::scene::{self as hands, Motion};
use crate::tasks::lane::road::{self, Scene};
use crate::tasks::wafer::generator as wafer;

/// Frames generated at a time for each stream before the next batch (from the next seed).
const BATCH: usize = 300;

#[derive(Clone, Debug, clap::Args)]
pub struct DemoArgs {
    /// Address to serve on (loopback only: the demo has no tokens).
    #[arg(long, default_value = server::DEFAULT_ADDR)]
    pub addr: SocketAddr,
    /// Frames per second for the lane and hands streams (the wafer run goes at a fifth of it).
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
}

/// One generated stream: its name, model and where its next frames come from.
struct Feed {
    stream: &'static str,
    model: &'static str,
    every: Duration,
    batch: fn(u64) -> Vec<Vec<f32>>,
}

fn lane_batch(seed: u64) -> Vec<Vec<f32>> {
    road::generate(&Scene::test(), 1, BATCH, seed).into_iter().flat_map(|s| s.frames).collect()
}

fn hands_batch(seed: u64) -> Vec<Vec<f32>> {
    hands::generate(Motion::Everything, BATCH, seed).frames
}

fn wafer_batch(seed: u64) -> Vec<Vec<f32>> {
    wafer::generate(BATCH, seed).traces.rows().into_iter().map(|r| r.to_vec()).collect()
}

/// `expectd demo`.
pub fn run(args: &DemoArgs) -> Result<(), ServerError> {
    server::init_tracing(server::LogFormat::Human);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|source| ServerError::Io { what: "runtime".into(), source })?;
    runtime.block_on(async {
        let listener = TcpListener::bind(args.addr)
            .await
            .map_err(|source| ServerError::Io { what: format!("binding {}", args.addr), source })?;
        let addr = listener.local_addr().map_err(|source| ServerError::Io { what: "listener".into(), source })?;
        let every = Duration::from_secs_f64(1.0 / args.fps.clamp(0.1, 200.0));
        let feeds = [
            Feed { stream: "demo.lane", model: "lane", every, batch: lane_batch },
            Feed { stream: "demo.hands", model: "hands", every, batch: hands_batch },
            Feed { stream: "demo.wafer", model: "wafer", every: every * 5, batch: wafer_batch },
        ];
        let feeders: Vec<_> = feeds.into_iter().map(|f| tokio::spawn(feed(addr, f))).collect();
        info!(url = %format!("http://{addr}/"), "Demo streams are flowing; open the page.");
        let served = server::run(listener, ServerConfig::default(), server::shutdown_signal()).await;
        feeders.iter().for_each(|f| f.abort());
        served
    })
}

/// Posts the feed's frames forever, one every `feed.every`, with consecutive seqs.
async fn feed(addr: SocketAddr, feed: Feed) {
    let client: Client<HttpConnector, Full<Bytes>> = Client::builder(TokioExecutor::new()).build_http();
    let uri = format!("http://{addr}/v1/streams/{}/frames?fields=fault_score", feed.stream);
    let mut tick = tokio::time::interval(feed.every);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    for seed in 1.. {
        let frames = tokio::task::spawn_blocking(move || (feed.batch)(seed)).await.unwrap_or_default();
        for frame in frames {
            tick.tick().await;
            let body = serde_json::json!({ "model": feed.model, "frame": frame }).to_string();
            let request =
                hyper::Request::post(&uri).header("content-type", "application/json").body(Full::new(Bytes::from(body)));
            let Ok(request) = request else { continue };
            match client.request(request).await {
                Ok(r) if r.status().is_success() => {
                    // Read to the end, so the connection is kept for the next frame.
                    let _ = r.into_body().collect().await;
                }
                Ok(r) => warn!(stream = feed.stream, status = r.status().as_u16(), "Demo frame refused."),
                // The server is not up yet, or is shutting down.
                Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
            }
        }
    }
}
