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
