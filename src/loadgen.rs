//! `expectd loadgen`: drives a running expectd over HTTP/1.1 keep-alive, WebSocket, or the Open
//! Inference Protocol (REST with binary tensors, gRPC streaming) with synthetic frames, and
//! reports throughput, latency percentiles and errors by code.
//!
//! Loopback only, and bounded: it stops after `--duration` seconds or `--frames` frames,
//! whichever comes first.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use bytes::Bytes;
use futures_util::{SinkExt, StreamExt};
use hdrhistogram::Histogram;
use http_body_util::{BodyExt, Full};
use hyper_util::rt::TokioIo;
use rand::Rng;
use serde_json::json;
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;

use crate::net::rng_from_seed;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    /// POST /v1/streams/{stream}/frames over keep-alive connections.
    Http,
    /// One WebSocket per stream.
    Ws,
    /// Two frames to each of `--streams` new streams over HTTP, then the server's resident
    /// memory per stream (needs `--server-pid`).
    Fill,
    /// POST /v2/models/{model}/infer with the frame as binary tensor data and the outputs as
    /// binary data (every one, or those of `--query fields=`), `sequence_id` the stream, over
    /// keep-alive connections.
    V2,
    /// The Open Inference Protocol's gRPC ModelStreamInfer, one stream per `--streams` (at
    /// --addr, the server's --grpc-addr), raw binary contents (outputs as for v2).
    Grpc,
}

/// Which of several `--target`s a frame goes to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Routing {
    /// Each connection's frames to the targets in turn (every frame of a stream may land on
    /// another replica).
    RoundRobin,
    /// Every frame of a stream to the same target (by stream number), as a sticky balancer does.
    Sticky,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Encoding {
    Json,
    Binary,
}

#[derive(Debug, Clone, clap::Args)]
pub struct LoadgenArgs {
    /// Server address; must be a loopback address.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Servers sharing the streams (`serve --state redis://`), instead of --addr; give it once
    /// per replica. Each must be a loopback address.
    #[arg(long = "target")]
    pub targets: Vec<SocketAddr>,
    /// How frames are spread over several --target (HTTP and fill; a WebSocket stays on its
    /// stream's target).
    #[arg(long, value_enum, default_value = "sticky")]
    pub routing: Routing,
    #[arg(long, value_enum, default_value = "http")]
    pub transport: Transport,
    #[arg(long, value_enum, default_value = "json")]
    pub encoding: Encoding,
    /// Model name the frames are for.
    #[arg(long, default_value = "lane")]
    pub model: String,
    /// Values per frame (the model's input length).
    #[arg(long, default_value_t = 960)]
    pub frame_len: usize,
    /// Rows of a frame, for the Open Inference Protocol's tensor shape (rows × frame-len/rows).
    #[arg(long, default_value_t = 30)]
    pub frame_rows: usize,
    /// Distinct streams the frames go to.
    #[arg(long, default_value_t = 1000)]
    pub streams: usize,
    /// Concurrent HTTP connections (WebSocket: one connection per stream).
    #[arg(long, default_value_t = 32)]
    pub connections: usize,
    /// WebSocket and gRPC stream frames in flight per stream before waiting for a reply.
    #[arg(long, default_value_t = 1)]
    pub window: usize,
    /// Query string added to each request, e.g. `fields=output,fault_score`.
    #[arg(long)]
    pub query: Option<String>,
    /// Seconds to run (at most 600).
    #[arg(long, default_value_t = 10.0)]
    pub duration: f64,
    /// Stop after this many frames in all.
    #[arg(long, default_value_t = 10_000_000)]
    pub frames: u64,
    /// Client threads.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// The server's process id, to read its resident memory (fill transport).
    #[arg(long)]
    pub server_pid: Option<u32>,
    #[arg(long)]
    pub json: bool,
    #[arg(long, default_value_t = 7)]
    pub seed: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error("refusing to load {0}: the load generator only targets loopback addresses")]
    NotLoopback(SocketAddr),
    #[error("{0}")]
    Args(&'static str),
    #[error("cannot connect to {addr}: {message}")]
    Connect { addr: SocketAddr, message: String },
    #[error("cannot read the server's memory: {0}")]
    Memory(String),
    #[error("cannot start the client runtime: {0}")]
    Runtime(std::io::Error),
}

/// What one worker saw.
struct Tally {
    latency: Histogram<u64>,
    by_code: BTreeMap<String, u64>,
    frames: u64,
}

impl Tally {
    /// Latencies in µs from 1 µs to 60 s, at 3 significant figures.
    fn new() -> Result<Self, LoadError> {
        let latency = Histogram::new_with_bounds(1, 60_000_000, 3).map_err(|_| LoadError::Args("histogram bounds"))?;
        Ok(Tally { latency, by_code: BTreeMap::new(), frames: 0 })
    }

    fn record(&mut self, started: Instant, code: &str) {
        let _ = self.latency.record((started.elapsed().as_micros() as u64).max(1));
        self.frames += 1;
        *self.by_code.entry(code.to_string()).or_default() += 1;
    }

    fn merge(&mut self, other: Tally) {
        let _ = self.latency.add(&other.latency);
        self.frames += other.frames;
        for (k, v) in other.by_code {
            *self.by_code.entry(k).or_default() += v;
        }
    }
}

/// Shared limits: a deadline and a frame budget.
#[derive(Clone)]
struct Budget {
    deadline: Instant,
    remaining: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl Budget {
    fn take(&self) -> bool {
        use std::sync::atomic::Ordering;
        Instant::now() < self.deadline
            && self.remaining.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |n| n.checked_sub(1)).is_ok()
    }
}

impl LoadgenArgs {
    /// The servers to load: the --target list, else --addr.
    fn servers(&self) -> Vec<SocketAddr> {
        if self.targets.is_empty() {
            vec![self.addr]
        } else {
            self.targets.clone()
        }
    }

    /// The server stream `stream`'s `n`-th frame of this connection goes to.
    fn server_for(&self, stream: usize, n: usize) -> usize {
        let count = self.targets.len().max(1);
        match self.routing {
            Routing::RoundRobin => n % count,
            Routing::Sticky => stream % count,
        }
    }
}

pub fn run(args: &LoadgenArgs) -> Result<(), LoadError> {
    if let Some(far) = args.servers().into_iter().find(|a| !a.ip().is_loopback()) {
        return Err(LoadError::NotLoopback(far));
    }
    if args.streams == 0 || args.connections == 0 || args.window == 0 || args.frame_len == 0 {
        return Err(LoadError::Args("streams, connections, window and frame length must be positive"));
    }
    if args.frame_rows == 0 || args.frame_len % args.frame_rows != 0 {
        return Err(LoadError::Args("--frame-rows must divide --frame-len"));
    }
    if !(args.duration > 0.0 && args.duration <= 600.0) {
        return Err(LoadError::Args("--duration must be in (0, 600] seconds"));
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(args.threads.max(1))
        .enable_all()
        .build()
        .map_err(LoadError::Runtime)?;
    runtime.block_on(drive(args))
}

/// A few different frames, so the server never sees one body over and over.
fn frame_bodies(args: &LoadgenArgs) -> Vec<Bytes> {
    let mut rng = rng_from_seed(args.seed);
    (0..8)
        .map(|_| {
            let values: Vec<f32> = (0..args.frame_len).map(|_| rng.random_range(-1.0f32..1.0)).collect();
            match args.encoding {
                // The Open Inference Protocol's transports send the frame as binary data.
                _ if matches!(args.transport, Transport::V2 | Transport::Grpc) => {
                    Bytes::from(values.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>())
                }
                Encoding::Json => {
                    let rounded: Vec<f64> = values.iter().map(|v| (f64::from(*v) * 1e4).round() / 1e4).collect();
                    Bytes::from(json!({"model": args.model, "frame": rounded}).to_string())
                }
                Encoding::Binary => Bytes::from(values.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()),
            }
        })
        .collect()
}

async fn drive(args: &LoadgenArgs) -> Result<(), LoadError> {
    let bodies = frame_bodies(args);
    let rss_before = args.server_pid.map(resident_bytes).transpose()?;
    let started = Instant::now();
    let budget = Budget {
        deadline: started + Duration::from_secs_f64(args.duration),
        remaining: std::sync::Arc::new(std::sync::atomic::AtomicU64::new(match args.transport {
            Transport::Fill => args.streams as u64,
            _ => args.frames,
        })),
    };
    let workers = match args.transport {
        Transport::Http | Transport::Fill | Transport::V2 => args.connections,
        Transport::Ws | Transport::Grpc => args.streams,
    };
    let mut tasks = Vec::with_capacity(workers);
    for worker in 0..workers {
        let (args, bodies, budget) = (args.clone(), bodies.clone(), budget.clone());
        tasks.push(tokio::spawn(async move {
            match args.transport {
                Transport::Http | Transport::V2 => http_worker(&args, worker, &bodies, &budget).await,
                Transport::Grpc => grpc_worker(&args, worker, &bodies, &budget).await,
                Transport::Fill => fill_worker(&args, worker, &bodies, &budget).await,
                Transport::Ws => ws_worker(&args, worker, &bodies, &budget).await,
            }
        }));
    }
    let mut total = Tally::new()?;
    let mut first_error = None;
    for task in tasks {
        match task.await {
            Ok(Ok(t)) => total.merge(t),
            Ok(Err(e)) => first_error = first_error.or(Some(e)),
            Err(e) => first_error = first_error.or(Some(LoadError::Connect { addr: args.addr, message: e.to_string() })),
        }
    }
    let elapsed = started.elapsed().as_secs_f64();
    if total.frames == 0 {
        if let Some(e) = first_error {
            return Err(e);
        }
    }
    let rss_after = args.server_pid.map(resident_bytes).transpose()?;
    report(args, &total, elapsed, rss_before.zip(rss_after));
    Ok(())
}

fn report(args: &LoadgenArgs, t: &Tally, elapsed: f64, rss: Option<(u64, u64)>) {
    let q = |p: f64| t.latency.value_at_quantile(p) as f64 / 1000.0;
    let rate = t.frames as f64 / elapsed.max(1e-9);
    // Per stream actually created: a fill cut short by --duration holds fewer than --streams.
    let created = (t.by_code.get("200").copied().unwrap_or(0) / 2).max(1);
    let per_stream = rss.map(|(before, after)| after.saturating_sub(before) as f64 / created as f64);
    if args.json {
        println!(
            "{}",
            json!({
                "transport": format!("{:?}", args.transport).to_lowercase(),
                "encoding": format!("{:?}", args.encoding).to_lowercase(),
                "streams": args.streams, "connections": args.connections, "window": args.window,
                "targets": args.servers().len(), "routing": format!("{:?}", args.routing).to_lowercase(),
                "frames": t.frames, "seconds": elapsed, "frames_per_second": rate,
                "latency_ms": {"p50": q(0.5), "p99": q(0.99), "p999": q(0.999), "max": t.latency.max() as f64 / 1000.0},
                "codes": t.by_code,
                "server_rss_bytes": rss.map(|r| r.1), "bytes_per_stream": per_stream,
            })
        );
    } else {
        println!("{} frames in {elapsed:.2} s: {rate:.0} frames/s", t.frames);
        println!(
            "latency ms: p50 {:.3}  p99 {:.3}  p99.9 {:.3}  max {:.3}",
            q(0.5),
            q(0.99),
            q(0.999),
            t.latency.max() as f64 / 1000.0
        );
        println!("replies by code: {:?}", t.by_code);
        if let (Some((before, after)), Some(per)) = (rss, per_stream) {
            println!("server resident memory: {before} -> {after} bytes, {per:.0} bytes per stream");
        }
    }
}

async fn connect(addr: SocketAddr) -> Result<TcpStream, LoadError> {
    let stream = TcpStream::connect(addr).await.map_err(|e| LoadError::Connect { addr, message: e.to_string() })?;
    let _ = stream.set_nodelay(true);
    Ok(stream)
}

type Sender = hyper::client::conn::http1::SendRequest<Full<Bytes>>;

async fn http_connection(addr: SocketAddr) -> Result<Sender, LoadError> {
    let io = TokioIo::new(connect(addr).await?);
    let (sender, conn) =
        hyper::client::conn::http1::handshake(io).await.map_err(|e| LoadError::Connect { addr, message: e.to_string() })?;
    tokio::spawn(conn);
    Ok(sender)
}

/// One connection to each server, opened when first used.
struct Connections {
    servers: Vec<SocketAddr>,
    senders: Vec<Option<Sender>>,
}

impl Connections {
    fn new(args: &LoadgenArgs) -> Self {
        let servers = args.servers();
        Connections { senders: servers.iter().map(|_| None).collect(), servers }
    }

    /// Posts one frame to server `i`; a failed connection is opened again for the next frame.
    async fn post(&mut self, i: usize, args: &LoadgenArgs, stream: usize, body: Bytes) -> Result<String, LoadError> {
        let (addr, slot) = (self.servers[i], &mut self.senders[i]);
        let sender = match slot {
            Some(s) => s,
            None => slot.insert(http_connection(addr).await?),
        };
        let code = post(sender, addr, args, stream, body).await;
        if code == "io" {
            *slot = None;
        }
        Ok(code)
    }
}

/// The outputs an Open Inference Protocol request asks for: those of `--query fields=...`
/// (as the native routes trim their replies), else every one.
fn v2_outputs(args: &LoadgenArgs) -> Option<Vec<String>> {
    let query = args.query.as_deref()?;
    let fields = query.split('&').find_map(|pair| pair.strip_prefix("fields="))?;
    Some(fields.split(',').filter(|f| !f.is_empty()).map(str::to_string).collect())
}

/// The Open Inference Protocol request for one binary frame of stream `s{stream}`: the JSON
/// head, then the frame; and the head's length. Written as text, not through serde_json: the
/// client shares the cores with the server, and the native routes' bodies are made once.
fn v2_body(args: &LoadgenArgs, stream: usize, frame: &[u8]) -> (Bytes, usize) {
    let outputs = v2_outputs(args).map_or_else(String::new, |names| {
        let list: Vec<String> = names.iter().map(|n| format!("{{\"name\":{}}}", json!(n))).collect();
        format!(",\"outputs\":[{}]", list.join(","))
    });
    let head = format!(
        "{{\"parameters\":{{\"sequence_id\":\"s{stream}\",\"binary_data_output\":true}},\"inputs\":[{{\"name\":\"frame\",\
         \"datatype\":\"FP32\",\"shape\":[{},{}],\"parameters\":{{\"binary_data_size\":{}}}}}]{outputs}}}",
        args.frame_rows,
        args.frame_len / args.frame_rows,
        frame.len()
    );
    let mut body = Vec::with_capacity(head.len() + frame.len());
    body.extend_from_slice(head.as_bytes());
    body.extend_from_slice(frame);
    (Bytes::from(body), head.len())
}

/// Posts one frame; the reply's status code, or `io` when the connection failed.
async fn post(sender: &mut Sender, addr: SocketAddr, args: &LoadgenArgs, stream: usize, body: Bytes) -> String {
    if args.transport == Transport::V2 {
        let (body, head) = v2_body(args, stream, &body);
        let request = hyper::Request::post(format!("/v2/models/{}/infer", args.model))
            .header("host", addr.to_string())
            .header("content-type", "application/octet-stream")
            .header("inference-header-content-length", head)
            .body(Full::new(body));
        let Ok(request) = request else { return "bad_request".into() };
        return send(sender, request).await;
    }
    let content_type = match args.encoding {
        Encoding::Json => "application/json",
        Encoding::Binary => "application/octet-stream",
    };
    let mut query = match args.encoding {
        Encoding::Binary => format!("model={}", args.model),
        Encoding::Json => String::new(),
    };
    if let Some(extra) = &args.query {
        if !query.is_empty() {
            query.push('&');
        }
        query.push_str(extra);
    }
    let uri =
        if query.is_empty() { format!("/v1/streams/s{stream}/frames") } else { format!("/v1/streams/s{stream}/frames?{query}") };
    let request =
        hyper::Request::post(uri).header("host", addr.to_string()).header("content-type", content_type).body(Full::new(body));
    let Ok(request) = request else { return "bad_request".into() };
    send(sender, request).await
}

async fn send(sender: &mut Sender, request: hyper::Request<Full<Bytes>>) -> String {
    match sender.send_request(request).await {
        Ok(response) => {
            let status = response.status().as_u16().to_string();
            match response.into_body().collect().await {
                Ok(_) => status,
                Err(_) => "io".into(),
            }
        }
        Err(_) => "io".into(),
    }
}

async fn http_worker(args: &LoadgenArgs, worker: usize, bodies: &[Bytes], budget: &Budget) -> Result<Tally, LoadError> {
    let mut connections = Connections::new(args);
    let mut rng = rng_from_seed(args.seed ^ worker as u64);
    let mut tally = Tally::new()?;
    // Round-robin starts each connection on another server.
    let mut n = worker;
    while budget.take() {
        let stream = rng.random_range(0..args.streams);
        let body = bodies[rng.random_range(0..bodies.len())].clone();
        let started = Instant::now();
        let code = connections.post(args.server_for(stream, n), args, stream, body).await?;
        n += 1;
        tally.record(started, &code);
    }
    Ok(tally)
}

/// Worker `w` of `c` fills streams w, w + c, w + 2c, ...
async fn fill_worker(args: &LoadgenArgs, worker: usize, bodies: &[Bytes], budget: &Budget) -> Result<Tally, LoadError> {
    let mut connections = Connections::new(args);
    let mut tally = Tally::new()?;
    let mut stream = worker;
    while stream < args.streams && budget.take() {
        // Two frames, so the stream holds a previous expectation as a long-running one does.
        for (n, body) in [&bodies[stream % bodies.len()], &bodies[(stream + 1) % bodies.len()]].into_iter().enumerate() {
            let started = Instant::now();
            let code = connections.post(args.server_for(stream, n), args, stream, body.clone()).await?;
            tally.record(started, &code);
        }
        stream += args.connections;
    }
    Ok(tally)
}

async fn ws_worker(args: &LoadgenArgs, stream: usize, bodies: &[Bytes], budget: &Budget) -> Result<Tally, LoadError> {
    let extra = args.query.as_deref().map(|q| format!("&{q}")).unwrap_or_default();
    let servers = args.servers();
    let addr = servers[stream % servers.len()];
    let url = format!("ws://{addr}/v1/streams/s{stream}/ws?model={}{extra}", args.model);
    let tcp = connect(addr).await?;
    let (mut ws, _) =
        tokio_tungstenite::client_async(url, tcp).await.map_err(|e| LoadError::Connect { addr, message: e.to_string() })?;
    let mut tally = Tally::new()?;
    let mut in_flight = std::collections::VecDeque::with_capacity(args.window);
    let mut next = stream;
    let mut more = true;
    loop {
        while more && in_flight.len() < args.window {
            if !budget.take() {
                more = false;
                break;
            }
            let body = bodies[next % bodies.len()].clone();
            next += 1;
            let message = match args.encoding {
                Encoding::Binary => Message::Binary(body),
                Encoding::Json => Message::Text(String::from_utf8_lossy(&body).into_owned().into()),
            };
            if ws.feed(message).await.is_err() {
                more = false;
                break;
            }
            in_flight.push_back(Instant::now());
        }
        if ws.flush().await.is_err() || in_flight.is_empty() {
            break;
        }
        match ws.next().await {
            Some(Ok(Message::Text(reply))) => {
                let code = if reply.starts_with("{\"error\"") { error_code(&reply) } else { "ok".into() };
                if let Some(sent) = in_flight.pop_front() {
                    tally.record(sent, &code);
                }
            }
            Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
            Some(Ok(_)) => {}
        }
    }
    let _ = ws.close(None).await;
    Ok(tally)
}

async fn grpc_worker(args: &LoadgenArgs, stream: usize, bodies: &[Bytes], budget: &Budget) -> Result<Tally, LoadError> {
    use crate::server::oip::proto::grpc_inference_service_client::GrpcInferenceServiceClient;
    use crate::server::oip::proto::infer_parameter::ParameterChoice;
    use crate::server::oip::proto::model_infer_request::{InferInputTensor, InferRequestedOutputTensor};
    use crate::server::oip::proto::{InferParameter, ModelInferRequest};

    let servers = args.servers();
    let addr = servers[stream % servers.len()];
    let failed = |e: &dyn std::fmt::Display| LoadError::Connect { addr, message: e.to_string() };
    let mut client = GrpcInferenceServiceClient::connect(format!("http://{addr}")).await.map_err(|e| failed(&e))?;
    let (requests, outgoing) = tokio::sync::mpsc::channel::<ModelInferRequest>(args.window);
    let mut replies = client
        .model_stream_infer(tokio_stream::wrappers::ReceiverStream::new(outgoing))
        .await
        .map_err(|e| failed(&e))?
        .into_inner();
    let sequence = InferParameter { parameter_choice: Some(ParameterChoice::StringParam(format!("s{stream}"))) };
    let input = InferInputTensor {
        name: "frame".into(),
        datatype: "FP32".into(),
        shape: vec![args.frame_rows as i64, (args.frame_len / args.frame_rows) as i64],
        ..Default::default()
    };
    let outputs: Vec<InferRequestedOutputTensor> = v2_outputs(args)
        .unwrap_or_default()
        .into_iter()
        .map(|name| InferRequestedOutputTensor { name, ..Default::default() })
        .collect();
    let mut tally = Tally::new()?;
    let mut in_flight = std::collections::VecDeque::with_capacity(args.window);
    let (mut next, mut more) = (stream, true);
    loop {
        while more && in_flight.len() < args.window {
            if !budget.take() {
                more = false;
                break;
            }
            let request = ModelInferRequest {
                model_name: args.model.clone(),
                parameters: [("sequence_id".to_string(), sequence.clone())].into(),
                inputs: vec![input.clone()],
                outputs: outputs.clone(),
                raw_input_contents: vec![bodies[next % bodies.len()].to_vec()],
                ..Default::default()
            };
            next += 1;
            if requests.send(request).await.is_err() {
                more = false;
                break;
            }
            in_flight.push_back(Instant::now());
        }
        if in_flight.is_empty() {
            break;
        }
        match replies.message().await {
            Ok(Some(reply)) => {
                let code = if reply.error_message.is_empty() { "ok" } else { "error" };
                if let Some(sent) = in_flight.pop_front() {
                    tally.record(sent, code);
                }
            }
            Ok(None) | Err(_) => break,
        }
    }
    Ok(tally)
}

fn error_code(reply: &str) -> String {
    serde_json::from_str::<serde_json::Value>(reply)
        .ok()
        .and_then(|v| v.pointer("/error/code").and_then(|c| c.as_str()).map(str::to_string))
        .unwrap_or_else(|| "error".into())
}

/// Resident set size of a process, from /proc.
fn resident_bytes(pid: u32) -> Result<u64, LoadError> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).map_err(|e| LoadError::Memory(e.to_string()))?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .map(|kb| kb * 1024)
        .ok_or_else(|| LoadError::Memory("no VmRSS line".into()))
}
