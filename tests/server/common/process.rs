//! The `expectd serve` binary as an operator runs it: its own process on 127.0.0.1:0 (the
//! address read from its JSON log), its peak memory, SIGTERM, and what it logged.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{mpsc, Arc, Mutex};
use std::time::Duration;

use super::Http;

pub struct ServerProcess {
    http: Http,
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

/// `expectd serve ARGS`, through `sh -c SHELL` first when given (to set limits the process
/// inherits, as `ulimit` does). `EXPECTD_BIN` runs another build instead (to see these tests
/// fail on an older one).
fn command(shell: Option<&str>, args: &[&str]) -> Command {
    let binary = std::env::var_os("EXPECTD_BIN").unwrap_or_else(|| env!("CARGO_BIN_EXE_expectd").into());
    let mut command = match shell {
        Some(shell) => {
            let mut c = Command::new("sh");
            c.args(["-c".as_ref(), format!("{shell}; exec \"$0\" \"$@\"").as_ref(), binary.as_os_str()]);
            c
        }
        None => Command::new(binary),
    };
    command
        .args(["serve", "--addr", "127.0.0.1:0", "--log-format", "json", "--workers", "2"])
        .args(args)
        .env_remove("RUST_LOG")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    command
}

/// The address of a `Serving.` log line.
fn serving_addr(line: &str) -> Option<SocketAddr> {
    let event: serde_json::Value = serde_json::from_str(line).ok()?;
    let fields = &event["fields"];
    (fields["message"] == "Serving.").then(|| fields["addr"].as_str()?.parse().ok())?
}

impl ServerProcess {
    /// Starts `expectd serve ARGS` and waits until it answers `/healthz`; `Err` with its exit
    /// when it stops instead.
    pub async fn try_start(args: &[&str]) -> Result<ServerProcess, Exit> {
        Self::try_start_in(None, args).await
    }

    /// As [`ServerProcess::start`], run by `sh -c "SHELL; exec expectd serve ARGS"`.
    pub async fn start_in_shell(shell: &str, args: &[&str]) -> ServerProcess {
        match Self::try_start_in(Some(shell), args).await {
            Ok(server) => server,
            Err(exit) => panic!("the server did not start: {exit:?}"),
        }
    }

    async fn try_start_in(shell: Option<&str>, args: &[&str]) -> Result<ServerProcess, Exit> {
        let mut child = command(shell, args).spawn().expect("spawn expectd");
        let stderr = child.stderr.take().expect("stderr");
        let log = Arc::new(Mutex::new(Vec::new()));
        let (found, addr) = mpsc::channel();
        let lines = log.clone();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(addr) = serving_addr(&line) {
                    let _ = found.send(addr);
                }
                lines.lock().expect("log").push(line);
            }
        });
        let addr = tokio::task::spawn_blocking(move || addr.recv_timeout(Duration::from_secs(30))).await.expect("reader");
        let Ok(addr) = addr else {
            let status = child.wait().expect("wait");
            std::thread::sleep(Duration::from_millis(50));
            let log = log.lock().expect("log").join("\n");
            return Err(Exit { status, log });
        };
        let server = ServerProcess { http: Http::new(addr), child: Some(child), log };
        server.wait_until_healthy().await;
        Ok(server)
    }

    pub async fn start(args: &[&str]) -> ServerProcess {
        match Self::try_start(args).await {
            Ok(server) => server,
            Err(exit) => panic!("the server did not start: {exit:?}"),
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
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

    /// SIGTERM, and the exit once the server has finished (snapshot written).
    pub async fn terminate(mut self) -> Exit {
        let pid = self.pid().to_string();
        let sent = Command::new("kill").args(["-TERM", &pid]).status().expect("kill");
        assert!(sent.success(), "kill -TERM {pid}");
        let mut child = self.child.take().expect("running");
        let status = tokio::task::spawn_blocking(move || child.wait()).await.expect("join").expect("wait");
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

/// Runs `expectd serve ARGS` expecting it to refuse to start.
pub async fn refused(args: &[&str]) -> Exit {
    match ServerProcess::try_start(args).await {
        Ok(server) => panic!("the server started on {} but should have refused", server.addr),
        Err(exit) => exit,
    }
}
