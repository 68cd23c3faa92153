//! The `expectd serve` binary as an operator runs it: its own process on 127.0.0.1:0 (the
//! addresses read from its JSON log), its log lines as they come, signals, peak memory, and its
//! exit. Every wait is bounded: a server that neither serves nor exits is killed and the test
//! fails, rather than hanging the run.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::Value;

use super::Http;

/// How long a server may take to say `Serving.` or to exit.
const START_WITHIN: Duration = Duration::from_secs(30);

pub struct ServerProcess {
    http: Http,
    /// The admin listener's address, when `--admin-addr` was given.
    pub admin: Option<SocketAddr>,
    /// `None` once waited for.
    child: Option<Child>,
    log: Arc<Mutex<Vec<String>>>,
}

impl std::ops::Deref for ServerProcess {
    type Target = Http;
    fn deref(&self) -> &Http {
        &self.http
    }
}

/// How a server that was told to stop, or would not start, ended.
#[derive(Debug)]
pub struct Exit {
    pub status: ExitStatus,
    /// Its stderr: one JSON log line per event, then any error `main` printed.
    pub log: String,
}

/// `expectd serve ARGS`, on a free loopback port unless ARGS name an address, logging JSON
/// unless they name a format, with 2 workers unless they say. `EXPECTD_BIN` runs another build
/// instead (to see these tests fail on an older one).
pub fn serve_command(args: &[&str]) -> Command {
    in_shell(None, args)
}

/// [`serve_command`], through `sh -c "SHELL; exec expectd serve ARGS"` when SHELL is given (to
/// set limits the process inherits, as `ulimit` does).
pub fn in_shell(shell: Option<&str>, args: &[&str]) -> Command {
    let binary = std::env::var_os("EXPECTD_BIN").unwrap_or_else(|| env!("CARGO_BIN_EXE_expectd").into());
    let mut command = match shell {
        Some(shell) => {
            let mut c = Command::new("sh");
            c.args(["-c".as_ref(), format!("{shell}; exec \"$0\" \"$@\"").as_ref(), binary.as_os_str()]);
            c
        }
        None => Command::new(binary),
    };
    command.arg("serve");
    for (flag, default) in [("--addr", "127.0.0.1:0"), ("--log-format", "json"), ("--workers", "2")] {
        if !args.contains(&flag) {
            command.args([flag, default]);
        }
    }
    command.args(args).env_remove("RUST_LOG").stdin(Stdio::null()).stdout(Stdio::null()).stderr(Stdio::piped());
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

impl ServerProcess {
    /// Runs `command` (an `expectd serve`, however wrapped) and waits for its `Serving.` line;
    /// `Err` with its exit when it exits first. One that does neither within 30 s is killed
    /// and the test fails.
    pub fn spawn(mut command: Command) -> Result<ServerProcess, Exit> {
        let mut child = command.spawn().expect("spawn expectd");
        let stderr = child.stderr.take().expect("stderr piped");
        let log = Arc::new(Mutex::new(Vec::new()));
        let (serving, ready) = mpsc::channel();
        let lines = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if line.contains("Serving.") {
                    let _ = serving.send(line.clone());
                }
                lines.lock().expect("log").push(line);
            }
        });
        match ready.recv_timeout(START_WITHIN) {
            Ok(line) => {
                let addr = field(&line, "addr").and_then(|a| a.parse().ok()).expect("address in the Serving line");
                let admin = field(&line, "admin").and_then(|a| a.parse().ok());
                Ok(ServerProcess { http: Http::new(addr), admin, child: Some(child), log })
            }
            // stderr closed without a Serving line: the process is exiting by itself.
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                let status = child.wait().expect("wait");
                Err(Exit { status, log: log.lock().expect("log").join("\n") })
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {
                let _ = child.kill();
                let _ = child.wait();
                panic!("the server neither served nor exited within {START_WITHIN:?}: {:?}", log.lock().expect("log"));
            }
        }
    }

    /// `expectd serve ARGS` from a blocking test; panics if it does not start.
    pub fn start_blocking(args: &[&str]) -> ServerProcess {
        Self::spawn(serve_command(args)).unwrap_or_else(|exit| panic!("the server did not start: {exit:?}"))
    }

    /// Starts `expectd serve ARGS` and waits until it answers `/healthz`; `Err` with its exit
    /// when it stops instead.
    pub async fn try_start(args: &[&str]) -> Result<ServerProcess, Exit> {
        Self::try_start_in(None, args).await
    }

    pub async fn start(args: &[&str]) -> ServerProcess {
        Self::try_start(args).await.unwrap_or_else(|exit| panic!("the server did not start: {exit:?}"))
    }

    /// As [`ServerProcess::start`], run by `sh -c "SHELL; exec expectd serve ARGS"`.
    pub async fn start_in_shell(shell: &str, args: &[&str]) -> ServerProcess {
        Self::try_start_in(Some(shell), args).await.unwrap_or_else(|exit| panic!("the server did not start: {exit:?}"))
    }

    async fn try_start_in(shell: Option<&str>, args: &[&str]) -> Result<ServerProcess, Exit> {
        let command = in_shell(shell, args);
        let server = tokio::task::spawn_blocking(move || Self::spawn(command)).await.expect("starter")?;
        server.wait_until_healthy().await;
        Ok(server)
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    pub fn signal(&self, signal: rustix::process::Signal) {
        let pid = rustix::process::Pid::from_raw(self.pid() as i32).expect("a running server");
        rustix::process::kill_process(pid, signal).expect("signal");
    }

    /// The most memory the process has held at once (VmHWM), in bytes.
    pub fn peak_rss(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.pid())).expect("/proc status");
        let kib = status
            .lines()
            .find_map(|l| l.strip_prefix("VmHWM:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .expect("VmHWM");
        kib * 1024
    }

    /// Every log line so far.
    pub fn log(&self) -> Vec<String> {
        self.log.lock().expect("log").clone()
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

    /// SIGTERM, and the exit once the server has finished (snapshot written); killed, and the
    /// test failed, if that takes over 30 s.
    pub async fn terminate(mut self) -> Exit {
        self.signal(rustix::process::Signal::TERM);
        let mut child = self.child.take().expect("running");
        let waited = tokio::task::spawn_blocking(move || {
            let deadline = Instant::now() + START_WITHIN;
            loop {
                match child.try_wait().expect("wait") {
                    Some(status) => return Ok(status),
                    None if Instant::now() > deadline => {
                        let _ = child.kill();
                        let _ = child.wait();
                        return Err(());
                    }
                    None => std::thread::sleep(Duration::from_millis(20)),
                }
            }
        });
        let status = waited.await.expect("join").unwrap_or_else(|()| panic!("no exit within {START_WITHIN:?} of SIGTERM"));
        // The log reader may still be reading the last lines.
        std::thread::sleep(Duration::from_millis(50));
        Exit { status, log: self.log().join("\n") }
    }
}

impl Drop for ServerProcess {
    fn drop(&mut self) {
        if let Some(child) = self.child.as_mut() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// Runs `command`, expecting it to refuse to start: its exit (unsuccessful, by itself).
pub fn refusal(command: Command) -> Exit {
    match ServerProcess::spawn(command) {
        Ok(server) => panic!("the server started on {} but should have refused", server.addr),
        Err(exit) => {
            assert!(!exit.status.success(), "a refusal exits unsuccessfully: {exit:?}");
            exit
        }
    }
}

/// Runs `expectd serve ARGS` from an async test, expecting it to refuse to start.
pub async fn refused(args: &[&str]) -> Exit {
    let command = serve_command(args);
    tokio::task::spawn_blocking(move || refusal(command)).await.expect("starter")
}

/// `expectd ARGS` (another command than `serve`), to its end: its exit status and output. One
/// that runs for over 30 s is killed and the test fails.
pub async fn expectd(args: &[&str]) -> std::process::Output {
    let binary = std::env::var_os("EXPECTD_BIN").unwrap_or_else(|| env!("CARGO_BIN_EXE_expectd").into());
    let mut command = Command::new(binary);
    command.args(args).env_remove("RUST_LOG").stdin(Stdio::null()).stdout(Stdio::piped()).stderr(Stdio::piped());
    let child = command.spawn().expect("spawn expectd");
    let pid = child.id();
    let waited = tokio::task::spawn_blocking(move || child.wait_with_output());
    match tokio::time::timeout(START_WITHIN, waited).await {
        Ok(output) => output.expect("join").expect("output"),
        Err(_) => {
            if let Some(pid) = rustix::process::Pid::from_raw(pid as i32) {
                let _ = rustix::process::kill_process(pid, rustix::process::Signal::KILL);
            }
            panic!("expectd {args:?} did not finish within {START_WITHIN:?}");
        }
    }
}

/// A `redis-server` of the test's own, on a loopback port, its files (the AOF) in a folder the
/// test owns. Killed when dropped.
pub struct RedisProcess {
    pub port: u16,
    child: Option<Child>,
}

/// How long a Redis may take to answer PING (loading its AOF included).
const REDIS_WITHIN: Duration = Duration::from_secs(10);

impl RedisProcess {
    /// On a free port; `aof`: `appendonly yes` (fsync every second), else nothing persisted.
    pub fn start(dir: &std::path::Path, aof: bool) -> RedisProcess {
        let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port").port();
        Self::start_at(dir, port, aof)
    }

    /// On `port` (a restart where the replicas expect it), reading what `dir` holds.
    pub fn start_at(dir: &std::path::Path, port: u16, aof: bool) -> RedisProcess {
        let mut command = Command::new("redis-server");
        let port_text = port.to_string();
        let dir_text = dir.to_str().expect("a UTF-8 temp path");
        command
            .args(["--port", &port_text, "--bind", "127.0.0.1", "--dir", dir_text, "--save", ""])
            .args(["--appendonly", if aof { "yes" } else { "no" }, "--daemonize", "no", "--loglevel", "warning"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        let child = command.spawn().expect("redis-server (apt-get install redis-server)");
        let redis = RedisProcess { port, child: Some(child) };
        let deadline = Instant::now() + REDIS_WITHIN;
        while !redis.answers() {
            assert!(Instant::now() < deadline, "redis-server did not answer PING within {REDIS_WITHIN:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
        redis
    }

    pub fn url(&self) -> String {
        format!("redis://127.0.0.1:{}", self.port)
    }

    /// A raw `PING` answered `+PONG` (not `-LOADING`).
    fn answers(&self) -> bool {
        use std::io::{Read, Write};
        let Ok(mut socket) = std::net::TcpStream::connect(("127.0.0.1", self.port)) else { return false };
        let _ = socket.set_read_timeout(Some(Duration::from_secs(1)));
        let mut reply = [0u8; 7];
        socket.write_all(b"PING\r\n").is_ok() && socket.read_exact(&mut reply).is_ok() && &reply == b"+PONG\r\n"
    }

    /// SIGTERM (Redis flushes its AOF and exits), waited for up to 10 s; returns its port.
    pub fn stop(mut self) -> u16 {
        let mut child = self.child.take().expect("running");
        if let Some(pid) = rustix::process::Pid::from_raw(child.id() as i32) {
            let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
        }
        let deadline = Instant::now() + REDIS_WITHIN;
        while child.try_wait().expect("wait").is_none() {
            if Instant::now() > deadline {
                let _ = child.kill();
                let _ = child.wait();
                panic!("redis-server did not stop within {REDIS_WITHIN:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.port
    }
}

impl Drop for RedisProcess {
    fn drop(&mut self) {
        if let Some(child) = self.child.as_mut() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
