//! The page in a real browser: Debian's `chromium` driven over WebDriver (`chromedriver`,
//! through `fantoccini`), headless, with no outside network. Skipped, saying why, only when
//! chromedriver is not installed (`.ci/run` installs it). Every wait is bounded.

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use crate::common::*;
use fantoccini::{Client, ClientBuilder};
use hyper::StatusCode;
use serde_json::{json, Value};
use std::process::{Child, Command};

/// One browser at a time: the machine has few cores.
static ONE_BROWSER: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

fn find(name: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")?.to_str()?.split(':').map(|d| Path::new(d).join(name)).find(|p| p.is_file())
}

struct Browser {
    client: Client,
    _driver: Driver,
    _profile: tempfile::TempDir,
}

/// chromedriver, killed when the test ends however it ends.
struct Driver(Child);

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Browser {
    /// chromedriver and a headless chromium; `None` (and why, printed) without chromedriver.
    async fn start() -> Option<Browser> {
        let Some(driver) = find("chromedriver") else {
            eprintln!("skipped: no chromedriver on PATH (apt-get install chromium chromium-driver)");
            return None;
        };
        let chromium = find("chromium").or_else(|| find("chromium-browser")).expect("chromedriver without chromium");
        let port = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).expect("a free port").port();
        let child = Command::new(driver)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map(Driver)
            .expect("chromedriver starts");
        let profile = tempfile::tempdir().expect("profile dir");
        let args = [
            "--headless=new".to_string(),
            "--no-sandbox".into(),
            "--disable-gpu".into(),
            "--disable-background-networking".into(),
            "--disable-component-update".into(),
            "--no-first-run".into(),
            "--window-size=1400,1000".into(),
            format!("--user-data-dir={}", profile.path().display()),
        ];
        let caps = json!({"goog:chromeOptions": {"binary": chromium, "args": args}});
        let caps = caps.as_object().cloned().expect("an object");
        let url = format!("http://127.0.0.1:{port}");
        let deadline = Instant::now() + Duration::from_secs(20);
        let client = loop {
            let connector = hyper_util::client::legacy::connect::HttpConnector::new();
            let attempt = tokio::time::timeout(
                Duration::from_secs(15),
                ClientBuilder::new(connector).capabilities(caps.clone()).connect(&url),
            )
            .await;
            match attempt {
                Ok(Ok(client)) => break client,
                _ if Instant::now() < deadline => tokio::time::sleep(Duration::from_millis(200)).await,
                other => panic!("no WebDriver session: {other:?}"),
            }
        };
        Some(Browser { client, _driver: child, _profile: profile })
    }

    async fn goto(&self, url: &str) {
        tokio::time::timeout(Duration::from_secs(10), self.client.goto(url)).await.expect("bounded").expect("goto");
    }

    async fn js(&self, script: &str) -> Value {
        tokio::time::timeout(Duration::from_secs(5), self.client.execute(script, vec![]))
            .await
            .expect("bounded")
            .expect("script runs")
    }

    /// Polls `script` until it returns something other than `null` / `false`.
    async fn until(&self, what: &str, within: Duration, script: &str) -> Value {
        let deadline = Instant::now() + within;
        loop {
            let v = self.js(script).await;
            if !(v.is_null() || v == Value::Bool(false)) {
                return v;
            }
            if Instant::now() >= deadline {
                let page = self.js("return document.getElementById('main').outerHTML.slice(0, 3000)").await;
                panic!("{what}: not within {within:?}; the page: {page}");
            }
            tokio::time::sleep(Duration::from_millis(25)).await;
        }
    }

    /// A screenshot, checked to be a PNG that is not one flat colour, written under the test's
    /// output folder.
    async fn screenshot(&self, name: &str) -> PathBuf {
        let png =
            tokio::time::timeout(Duration::from_secs(10), self.client.screenshot()).await.expect("bounded").expect("screenshot");
        let img = image::load_from_memory_with_format(&png, image::ImageFormat::Png).expect("a PNG").to_rgb8();
        let first = img.get_pixel(0, 0);
        let differing = img.pixels().filter(|p| *p != first).count();
        assert!(differing > (img.width() * img.height() / 50) as usize, "{name} is blank");
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("browser");
        std::fs::create_dir_all(&dir).expect("output folder");
        let path = dir.join(format!("{name}.png"));
        std::fs::write(&path, png).expect("write screenshot");
        path
    }

    async fn close(self) {
        let _ = tokio::time::timeout(Duration::from_secs(5), self.client.close()).await;
    }
}

/// A stream's view has its events open (frames posted from now on are shown).
const SUBSCRIBED: &str = "return document.getElementById('main').dataset.subscribed === 'yes'";

fn lane_frames(n: usize) -> Vec<Vec<f32>> {
    use expectd::tasks::lane::road::{generate, Scene};
    generate(&Scene::test(), 1, n, 5).into_iter().flat_map(|s| s.frames).collect()
}

fn wafer_traces(n: usize) -> Vec<Vec<f32>> {
    let run = expectd::tasks::wafer::generator::generate(n, 9);
    run.traces.rows().into_iter().zip(&run.labels).filter(|(_, l)| l.is_none()).map(|(r, _)| r.to_vec()).collect()
}

/// A trace with a plasma arc far beyond any normal strike.
fn arc(trace: &[f32]) -> Vec<f32> {
    trace.iter().enumerate().map(|(i, v)| if (2..6).contains(&i) { v + 0.8 } else { *v }).collect()
}

#[tokio::test]
async fn the_page_shows_the_streams_live_in_a_browser() {
    let _one = ONE_BROWSER.lock().await;
    let Some(browser) = Browser::start().await else { return };
    let server = TestServer::start(config()).await;
    let base = format!("http://{}", server.addr);
    let lane = lane_frames(40);
    let wafers = wafer_traces(60);
    for i in 0..10 {
        assert_eq!(server.frame("lane1", "lane", None, &lane[i]).await.status, StatusCode::OK);
        assert_eq!(server.frame("hands1", "hands", None, &hands_frame(i)).await.status, StatusCode::OK);
        assert_eq!(server.frame("wafer1", "wafer", None, &wafers[i]).await.status, StatusCode::OK);
    }

    // 1. The overview lists each stream with the fault score the API reports.
    browser.goto(&format!("{base}/")).await;
    let rows = browser
        .until(
            "three rows",
            Duration::from_secs(5),
            "const r = [...document.querySelectorAll('#streams tr')]; \
             return r.length === 3 ? r.map(t => [t.dataset.stream, t.querySelector('.score').dataset.score]) : null",
        )
        .await;
    for row in rows.as_array().expect("rows") {
        let name = row[0].as_str().expect("name");
        let api = server.get(&format!("/v1/streams/{name}")).await.json();
        let shown: f32 = row[1].as_str().expect("score").parse().expect("a number");
        assert_eq!(shown, api["last_fault_score"].as_f64().expect("score") as f32, "{name}");
    }
    browser.screenshot("overview").await;

    // 3. A wafer fault turns the stream's alarm on in the overview within a second.
    browser.until("live", Duration::from_secs(5), "return document.getElementById('live').classList.contains('on')").await;
    let alarm_of = "return document.querySelector('tr[data-stream=\"wafer1\"]').dataset.alarm";
    assert_eq!(browser.js(alarm_of).await, "off");
    let fault = server.frame("wafer1", "wafer", None, &arc(&wafers[10])).await.json();
    let posted = Instant::now();
    assert!(fault["fault_score"].as_f64().expect("score") >= expectd::server::FAULT_ALARM_SCORE as f64, "{fault}");
    browser.until("alarm on", Duration::from_secs(1), &format!("{alarm_of} === 'on'")).await;
    eprintln!("alarm shown {:?} after the fault frame's reply", posted.elapsed());
    browser.screenshot("overview-alarm").await;

    // 2. A stream's view: four images of the model's width, a growing chart, the marker at output.x.
    browser.goto(&format!("{base}/#/stream/lane1")).await;
    browser.until("subscribed", Duration::from_secs(5), SUBSCRIBED).await;
    let mut last = Value::Null;
    for f in &lane[10..13] {
        last = server.frame("lane1", "lane", None, f).await.json();
    }
    let widths = browser
        .until(
            "four images",
            Duration::from_secs(5),
            "const w = [...document.querySelectorAll('.layers img')].map(i => i.complete ? i.naturalWidth : 0); \
             return w.length === 4 && w.every(x => x > 0) ? w : null",
        )
        .await;
    assert_eq!(widths, json!([32, 32, 32, 32]), "the lane model's frames are 32 wide");
    const POINTS: &str = "return Number(document.getElementById('chart').dataset.points || 0)";
    let before = browser.js(POINTS).await.as_u64().expect("count");
    for f in &lane[13..20] {
        last = server.frame("lane1", "lane", None, f).await.json();
    }
    let seq = last["seq"].as_u64().expect("seq");
    browser
        .until(
            "the last frame shown",
            Duration::from_secs(5),
            &format!("return document.getElementById('main').dataset.shownSeq === '{seq}'"),
        )
        .await;
    let after = browser.js(POINTS).await.as_u64().expect("count");
    assert!(after >= before + 7, "the chart grew from {before} to {after}");
    let x = browser.js("return document.getElementById('marker').dataset.x").await;
    let drawn: f32 = x.as_str().expect("marker x").parse().expect("a number");
    assert_eq!(drawn, last["output"]["x"].as_f64().expect("output.x") as f32, "the marker is at output.x");
    browser.screenshot("stream-lane").await;

    browser.goto(&format!("{base}/#/stream/hands1")).await;
    browser.until("subscribed", Duration::from_secs(5), SUBSCRIBED).await;
    server.frame("hands1", "hands", None, &hands_frame(11)).await;
    browser.until("hands drawn", Duration::from_secs(5), "return document.querySelectorAll('#overlay circle').length >= 2").await;
    browser.screenshot("stream-hands").await;

    browser.goto(&format!("{base}/#/stream/wafer1")).await;
    browser.until("subscribed", Duration::from_secs(5), SUBSCRIBED).await;
    server.frame("wafer1", "wafer", None, &wafers[12]).await;
    server.frame("wafer1", "wafer", None, &arc(&wafers[13])).await;
    let plotted = browser
        .until("the trace plotted", Duration::from_secs(5), "const a = document.getElementById('actual'); return a && document.getElementById('expected') ? Number(a.dataset.points) : null")
        .await;
    assert_eq!(plotted.as_u64(), Some(wafers[0].len() as u64));
    browser
        .until(
            "the fault type",
            Duration::from_secs(5),
            "return document.getElementById('fault-type').textContent.startsWith('fault')",
        )
        .await;
    browser.screenshot("stream-wafer").await;

    browser.goto(&format!("{base}/#/models")).await;
    browser.until("the models", Duration::from_secs(5), "return document.querySelectorAll('#models tr').length >= 5").await;
    browser.screenshot("models").await;
    browser.close().await;
    server.stop().await.expect("stop with the page open");
}

#[tokio::test]
async fn five_thousand_streams_render_a_page_at_once() {
    let _one = ONE_BROWSER.lock().await;
    let Some(browser) = Browser::start().await else { return };
    let server = TestServer::start(expectd::server::ServerConfig {
        store: expectd::stream::StoreConfig { max_streams: 10_000, ..config().store },
        ..config()
    })
    .await;
    let names: Vec<String> = (0..5000).map(|i| format!("cam{i:05}")).collect();
    let first = frame(1);
    for chunk in names.chunks(50) {
        let posts = chunk.iter().map(|n| server.frame(n, "cross", None, &first));
        for reply in futures_util::future::join_all(posts).await {
            assert_eq!(reply.status, StatusCode::OK);
        }
    }
    let base = format!("http://{}", server.addr);
    browser.goto(&format!("{base}/")).await;
    let rendered = browser
        .until(
            "the first page",
            Duration::from_secs(5),
            "const m = document.getElementById('main'); return m.dataset.renderedAt ? Number(m.dataset.renderedAt) : null",
        )
        .await;
    let ms = rendered.as_f64().expect("ms");
    eprintln!("first page of 5000 streams rendered {ms:.0} ms after navigation");
    assert!(ms < 1000.0, "first page after {ms} ms");
    assert_eq!(browser.js("return document.querySelectorAll('#streams tr').length").await, 50);

    // Responsive while every stream on the page steps: the next page within a second.
    let feeding = async {
        for i in 2..40 {
            let f = frame(i);
            let posts = names[..50].iter().map(|n| server.frame(n, "cross", None, &f));
            futures_util::future::join_all(posts).await;
        }
    };
    let paging = async {
        tokio::time::sleep(Duration::from_millis(200)).await;
        let clicked = Instant::now();
        browser.js("document.getElementById('next').click(); return true").await;
        browser
            .until(
                "page two",
                Duration::from_secs(1),
                "const r = document.querySelector('#streams tr'); return r && r.dataset.stream === 'cam00050'",
            )
            .await;
        clicked.elapsed()
    };
    let (_, paged) = tokio::join!(feeding, paging);
    eprintln!("next page shown {paged:?} after the click, with the streams stepping");
    browser.screenshot("overview-5000").await;
    browser.close().await;
    server.stop().await.expect("stop");
}
