//! The real server on 127.0.0.1:0, in-process or as its own process (`process`), and a small
//! HTTP client for it.

pub mod process;

use std::collections::HashMap;
use std::net::SocketAddr;
use std::time::Duration;

use bytes::Bytes;
use expectd::filter::{self, Model, RoleState, StepResult};
use expectd::server::{run, ServerConfig, ServerError};
use http_body_util::{BodyExt, Full};
use hyper::{HeaderMap, Method, Request, StatusCode};
use hyper_util::client::legacy::{connect::HttpConnector, Client};
use hyper_util::rt::TokioExecutor;
use serde_json::Value;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

pub struct TestServer {
    http: Http,
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<Result<(), ServerError>>,
}

impl std::ops::Deref for TestServer {
    type Target = Http;
    fn deref(&self) -> &Http {
        &self.http
    }
}

/// An HTTP/1.1 keep-alive client for one server.
pub struct Http {
    pub addr: SocketAddr,
    client: Client<HttpConnector, Full<Bytes>>,
}

pub struct Reply {
    pub status: StatusCode,
    pub headers: HeaderMap,
    pub body: Bytes,
}

impl Reply {
    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or(Value::Null)
    }

    /// The error code of an error reply.
    pub fn code(&self) -> String {
        self.json()["error"]["code"].as_str().unwrap_or("").to_string()
    }
}

impl TestServer {
    pub async fn start(config: ServerConfig) -> TestServer {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let addr = listener.local_addr().expect("addr");
        let (stop, stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(run(listener, config, async move {
            let _ = stopped.await;
        }));
        let server = TestServer { http: Http::new(addr), stop: Some(stop), task };
        server.wait_until_healthy().await;
        server
    }

    /// Signals shutdown and waits for the server to finish (snapshot written).
    pub async fn stop(mut self) -> Result<(), ServerError> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        tokio::time::timeout(Duration::from_secs(10), self.task).await.expect("bounded shutdown").expect("server task")
    }
}

impl Http {
    pub fn new(addr: SocketAddr) -> Http {
        Http { addr, client: Client::builder(TokioExecutor::new()).build_http() }
    }

    pub async fn wait_until_healthy(&self) {
        for _ in 0..100 {
            if self.try_request(Method::GET, "/healthz", None, Bytes::new()).await.is_ok_and(|r| r.status == StatusCode::OK) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        panic!("server did not come up");
    }

    pub async fn request(&self, method: Method, path: &str, content_type: Option<&str>, body: impl Into<Bytes>) -> Reply {
        self.try_request(method, path, content_type, body).await.expect("response")
    }

    pub async fn try_request(
        &self,
        method: Method,
        path: &str,
        content_type: Option<&str>,
        body: impl Into<Bytes>,
    ) -> Result<Reply, String> {
        let mut request = Request::builder().method(method).uri(format!("http://{}{}", self.addr, path));
        if let Some(ct) = content_type {
            request = request.header("content-type", ct);
        }
        let response =
            self.client.request(request.body(Full::new(body.into())).expect("request")).await.map_err(|e| e.to_string())?;
        let status = response.status();
        let headers = response.headers().clone();
        let body = response.into_body().collect().await.map_err(|e| e.to_string())?.to_bytes();
        Ok(Reply { status, headers, body })
    }

    pub async fn get(&self, path: &str) -> Reply {
        self.request(Method::GET, path, None, Bytes::new()).await
    }

    pub async fn post_json(&self, path: &str, body: &Value) -> Reply {
        self.request(Method::POST, path, Some("application/json"), body.to_string()).await
    }

    /// POSTs one JSON frame to `stream`.
    pub async fn frame(&self, stream: &str, model: &str, seq: Option<u64>, frame: &[f32]) -> Reply {
        let mut body = serde_json::json!({"model": model, "frame": frame});
        if let Some(seq) = seq {
            body["seq"] = seq.into();
        }
        self.post_json(&format!("/v1/streams/{stream}/frames"), &body).await
    }

    /// `/metrics` as `name{labels}` → value.
    pub async fn metrics(&self) -> HashMap<String, f64> {
        let text = String::from_utf8(self.get("/metrics").await.body.to_vec()).expect("utf-8");
        parse_metrics(&text)
    }
}

/// Prometheus text format: every sample line parsed; panics on a malformed one.
pub fn parse_metrics(text: &str) -> HashMap<String, f64> {
    text.lines()
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .map(|l| {
            let (name, value) = l.rsplit_once(' ').unwrap_or_else(|| panic!("malformed metric line {l:?}"));
            (name.to_string(), value.parse::<f64>().unwrap_or_else(|_| panic!("malformed value in {l:?}")))
        })
        .collect()
}

/// A small, quick test configuration.
pub fn config() -> ServerConfig {
    let mut config = ServerConfig::default();
    config.store.max_streams = 1000;
    config.shutdown_grace = Duration::from_secs(2);
    config
}

pub fn cross() -> Model {
    let models = expectd::builtin::builtin_models().expect("built-in models");
    models.into_iter().map(|f| f.model).find(|m| m.name() == "cross").expect("cross model")
}

/// A deterministic cross-sized frame in [0, 1].
pub fn frame(i: usize) -> Vec<f32> {
    (0..100).map(|j| ((i * 37 + j * 11 + (i * j) % 7) % 101) as f32 / 100.0).collect()
}

/// A 48×48 difference image with two hand-sized blobs, moving with `i` (for the hand models).
pub fn hands_frame(i: usize) -> Vec<f32> {
    let (a, b) = (30.0 + (i % 5) as f32, 14.0 - (i % 3) as f32);
    (0..48 * 48)
        .map(|k| {
            let (col, row) = ((k % 48) as f32, (k / 48) as f32);
            let blob = |x: f32, y: f32| if (col - x).hypot(row - y) <= 3.0 { 0.8 } else { 0.0 };
            blob(a, 28.0) + blob(b, 30.0)
        })
        .collect()
}

/// The pure step run over `frames` in order: what a stream must reply.
pub fn expected_results(model: &Model, frames: &[Vec<f32>]) -> Vec<StepResult> {
    let mut state = RoleState::new(model);
    frames
        .iter()
        .map(|f| {
            let step = filter::step(model, &state, f).expect("step");
            state = step.state;
            step.result
        })
        .collect()
}

pub fn floats(value: &Value) -> Option<Vec<f32>> {
    value.as_array().map(|a| a.iter().map(|v| v.as_f64().unwrap_or(f64::NAN) as f32).collect())
}

/// Asserts a JSON reply carries the pure step's result.
pub fn assert_reply_matches(reply: &Value, want: &StepResult) {
    assert_eq!(floats(&reply["expectation"]), want.expectation, "expectation in {reply}");
    assert_eq!(floats(&reply["difference"]), want.difference, "difference in {reply}");
    assert_eq!(reply["fault_score"].as_f64().map(|v| v as f32), Some(want.fault_score));
    if let filter::TaskOutput::Class { index, probabilities } = &want.output {
        assert_eq!(reply["output"]["class"].as_u64(), Some(*index as u64));
        assert_eq!(floats(&reply["output"]["probabilities"]).as_ref(), Some(probabilities));
    }
}
