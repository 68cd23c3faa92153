//! A real `expectd serve` process on 127.0.0.1:0, its log lines as they come, and a plain
//! blocking HTTP/1.1 client on real sockets.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

pub struct Serve {
    child: Child,
    pub addr: SocketAddr,
    pub admin: Option<SocketAddr>,
    lines: Arc<Mutex<Vec<String>>>,
}

/// The `expectd serve` command with `args`, listening on a free loopback port unless `args`
/// names an address, logging JSON unless `args` names a format. `EXPECTD_BIN` runs another
/// build instead (to see these tests fail on an older one).
pub fn serve_command(args: &[&str]) -> Command {
    let binary = std::env::var_os("EXPECTD_BIN").unwrap_or_else(|| env!("CARGO_BIN_EXE_expectd").into());
    let mut command = Command::new(binary);
    command.arg("serve");
    if !args.contains(&"--addr") {
        command.args(["--addr", "127.0.0.1:0"]);
    }
    if !args.contains(&"--log-format") {
        command.args(["--log-format", "json"]);
    }
    command.args(args).env_remove("RUST_LOG");
    command
}

/// A field of a log line, JSON (`fields.NAME`) or human (`NAME=value`).
fn field(line: &str, name: &str) -> Option<String> {
    if let Ok(json) = serde_json::from_str::<Value>(line) {
        return json["fields"][name].as_str().map(str::to_string);
    }
    let key = format!("{name}=");
    line.split_whitespace().find_map(|w| w.strip_prefix(key.as_str())).map(|v| v.trim_matches('"').to_string())
}

/// Runs `command`, which should exit by itself (a refusal to start), killing it after `within`
/// if it does not; its stderr, and whether it exited unsuccessfully by itself.
pub fn refused_within(mut command: Command, within: Duration) -> (bool, String) {
    let mut child = command.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().expect("spawn expectd");
    let deadline = Instant::now() + within;
    let status = loop {
        match child.try_wait().expect("wait") {
            Some(status) => break Some(status),
            None if Instant::now() > deadline => break None,
            None => std::thread::sleep(Duration::from_millis(50)),
        }
    };
    if status.is_none() {
        let _ = child.kill();
        let _ = child.wait();
    }
    let mut stderr = String::new();
    if let Some(mut pipe) = child.stderr.take() {
        let _ = pipe.read_to_string(&mut stderr);
    }
    (status.is_some_and(|s| !s.success()), stderr)
}

impl Serve {
    pub fn start(args: &[&str]) -> Serve {
        Serve::spawn(serve_command(args))
    }

    /// Runs `command` (an `expectd serve` however wrapped) and waits for its "Serving." line.
    pub fn spawn(mut command: Command) -> Serve {
        let mut child = command.stdout(Stdio::null()).stderr(Stdio::piped()).spawn().expect("spawn expectd");
        let stderr = child.stderr.take().expect("stderr");
        let lines = Arc::new(Mutex::new(Vec::new()));
        let (ready, serving) = std::sync::mpsc::channel::<Option<String>>();
        let kept = lines.clone();
        std::thread::spawn(move || {
            let mut sent = false;
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if !sent && line.contains("Serving.") {
                    let _ = ready.send(Some(line.clone()));
                    sent = true;
                }
                kept.lock().expect("log lock").push(line);
            }
            let _ = ready.send(None);
        });
        let line = match serving.recv_timeout(Duration::from_secs(60)) {
            Ok(Some(line)) => line,
            _ => {
                let _ = child.kill();
                panic!("server did not start: {:?}", lines.lock().expect("log lock"));
            }
        };
        let addr = field(&line, "addr").and_then(|a| a.parse().ok()).expect("address in the Serving line");
        let admin = field(&line, "admin").and_then(|a| a.parse().ok());
        Serve { child, addr, admin, lines }
    }

    pub fn signal(&self, signal: rustix::process::Signal) {
        let pid = rustix::process::Pid::from_raw(self.child.id() as i32).expect("pid");
        rustix::process::kill_process(pid, signal).expect("signal");
    }

    /// Every log line so far.
    pub fn log(&self) -> Vec<String> {
        self.lines.lock().expect("log lock").clone()
    }

    /// The JSON log lines whose message is `message`, waiting up to 5 s for at least one.
    pub fn logged(&self, message: &str) -> Vec<Value> {
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let found: Vec<Value> = self
                .log()
                .iter()
                .filter_map(|l| serde_json::from_str::<Value>(l).ok())
                .filter(|v| v["fields"]["message"] == message)
                .collect();
            if !found.is_empty() || Instant::now() > deadline {
                return found;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Serve {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[derive(Debug)]
pub struct Reply {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Reply {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(k, _)| k.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str())
    }

    pub fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or(Value::Null)
    }

    pub fn code(&self) -> String {
        self.json()["error"]["code"].as_str().unwrap_or("").to_string()
    }
}

/// Reads one reply (head, then `content-length` bytes of body, or to the end).
pub fn read_reply(stream: &mut impl Read) -> std::io::Result<Reply> {
    let mut bytes = Vec::new();
    let mut byte = [0u8; 1];
    while !bytes.ends_with(b"\r\n\r\n") {
        if stream.read(&mut byte)? == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        bytes.push(byte[0]);
    }
    let head = String::from_utf8_lossy(&bytes).to_string();
    let mut lines = head.split("\r\n");
    let status = lines.next().and_then(|l| l.split(' ').nth(1)).and_then(|s| s.parse().ok()).unwrap_or(0);
    let headers: Vec<(String, String)> =
        lines.filter_map(|l| l.split_once(':')).map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string())).collect();
    let length = headers.iter().find(|(k, _)| k == "content-length").and_then(|(_, v)| v.parse::<usize>().ok());
    let mut body = Vec::new();
    match length {
        Some(n) => {
            body.resize(n, 0);
            stream.read_exact(&mut body)?;
        }
        None if status != 101 => {
            stream.read_to_end(&mut body)?;
        }
        None => {}
    }
    Ok(Reply { status, headers, body })
}

/// One request on a new connection: `method path`, extra header lines, a body.
pub fn request(addr: SocketAddr, method: &str, path: &str, headers: &[(&str, &str)], body: &[u8]) -> Reply {
    let mut stream = TcpStream::connect(addr).expect("connect");
    stream.set_read_timeout(Some(Duration::from_secs(30))).expect("timeout");
    stream.write_all(&raw_request(addr, method, path, headers, body)).expect("send");
    read_reply(&mut stream).expect("reply")
}

pub fn raw_request(addr: SocketAddr, method: &str, path: &str, headers: &[(&str, &str)], body: &[u8]) -> Vec<u8> {
    let mut head = format!("{method} {path} HTTP/1.1\r\n");
    if !headers.iter().any(|(k, _)| k.eq_ignore_ascii_case("host")) {
        head.push_str(&format!("host: {addr}\r\n"));
    }
    for (k, v) in headers {
        head.push_str(&format!("{k}: {v}\r\n"));
    }
    head.push_str(&format!("content-length: {}\r\nconnection: close\r\n\r\n", body.len()));
    let mut bytes = head.into_bytes();
    bytes.extend_from_slice(body);
    bytes
}

pub fn get(addr: SocketAddr, path: &str, headers: &[(&str, &str)]) -> Reply {
    request(addr, "GET", path, headers, b"")
}

/// A JSON frame for `model` of `len` values.
pub fn frame_json(model: &str, len: usize, i: usize) -> Vec<u8> {
    let values: Vec<f32> = (0..len).map(|j| ((i * 31 + j * 7) % 97) as f32 / 97.0).collect();
    serde_json::json!({"model": model, "frame": values}).to_string().into_bytes()
}

pub fn post_frame(addr: SocketAddr, stream: &str, headers: &[(&str, &str)], i: usize) -> Reply {
    let mut all = vec![("content-type", "application/json")];
    all.extend_from_slice(headers);
    request(addr, "POST", &format!("/v1/streams/{stream}/frames"), &all, &frame_json("cross", 100, i))
}

/// Whether the server has closed `stream` (a read sees the end, or the connection is reset).
pub fn closed_by_server(stream: &mut TcpStream, within: Duration) -> bool {
    stream.set_read_timeout(Some(within)).expect("timeout");
    let mut buf = [0u8; 4096];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => return true,
            Ok(_) => continue,
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => return false,
            Err(_) => return true,
        }
    }
}

/// `/metrics` parsed as `name{labels}` → value.
pub fn metrics(addr: SocketAddr, headers: &[(&str, &str)]) -> std::collections::HashMap<String, f64> {
    let text = String::from_utf8(get(addr, "/metrics", headers).body).expect("utf-8");
    text.lines()
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .filter_map(|l| l.rsplit_once(' ').and_then(|(k, v)| Some((k.to_string(), v.parse().ok()?))))
        .collect()
}
