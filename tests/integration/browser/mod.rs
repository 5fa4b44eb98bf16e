//! A real browser for the dashboard's tests and benchmark: Debian's chromium, headless, driven
//! through chromedriver over WebDriver with fantoccini (docs/design.md §5.5).
#![allow(dead_code)]

use std::net::TcpListener;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use fantoccini::elements::Element;
use fantoccini::wd::WebDriverCompatibleCommand;
use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{json, Value};

/// The browser window: wide enough for two maps side by side.
pub const WINDOW: (u32, u32) = (1280, 1400);

/// chromedriver and a WebDriver session on it; both end on drop.
pub struct Browser {
    pub client: Client,
    driver: Child,
}

/// Where chromedriver is: `CHROMEDRIVER`, else Debian's path when it is installed.
fn chromedriver() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("CHROMEDRIVER") {
        return Some(PathBuf::from(p));
    }
    let debian = PathBuf::from("/usr/bin/chromedriver");
    debian.exists().then_some(debian)
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// `POST /session/{id}/se/log`: chromedriver's browser console log since the last read.
#[derive(Debug)]
struct BrowserLog;

impl WebDriverCompatibleCommand for BrowserLog {
    fn endpoint(
        &self,
        base_url: &url::Url,
        session_id: Option<&str>,
    ) -> Result<url::Url, url::ParseError> {
        base_url.join(&format!(
            "session/{}/se/log",
            session_id.unwrap_or_default()
        ))
    }

    fn method_and_body(&self, _: &url::Url) -> (http::Method, Option<String>) {
        (
            http::Method::POST,
            Some(json!({"type": "browser"}).to_string()),
        )
    }
}

impl Browser {
    /// Start chromedriver and a headless chromium session, or say that `test` is skipped when
    /// no chromedriver is installed (`.ci/run` installs Debian's and sets `CHROMEDRIVER`).
    pub async fn start(test: &str) -> Option<Self> {
        let Some(path) = chromedriver() else {
            println!(
                "skipped: {test} (no chromedriver: set CHROMEDRIVER or install Debian's \
                 chromium-driver; .ci/run does)"
            );
            return None;
        };
        let port = free_port();
        let driver = Command::new(&path)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("start {}: {e}", path.display()));
        let binary = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
        let mut caps = serde_json::Map::new();
        caps.insert(
            "goog:chromeOptions".into(),
            json!({
                "binary": binary,
                "args": [
                    "--headless=new", "--no-sandbox", "--disable-gpu",
                    "--disable-background-networking", "--no-first-run",
                    "--disable-dev-shm-usage",
                    format!("--window-size={},{}", WINDOW.0, WINDOW.1),
                ],
            }),
        );
        caps.insert("goog:loggingPrefs".into(), json!({"browser": "ALL"}));
        let url = format!("http://127.0.0.1:{port}");
        let deadline = Instant::now() + Duration::from_secs(30);
        let client = loop {
            let connector = hyper_util::client::legacy::connect::HttpConnector::new();
            match ClientBuilder::new(connector)
                .capabilities(caps.clone())
                .connect(&url)
                .await
            {
                Ok(c) => break c,
                Err(e) if Instant::now() > deadline => panic!("no WebDriver session: {e}"),
                Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        };
        Some(Self { client, driver })
    }

    /// Open `url` and wait for its document to load.
    pub async fn open(&self, url: &str) {
        self.client
            .goto(url)
            .await
            .unwrap_or_else(|e| panic!("open {url}: {e}"));
    }

    /// Run `script` (a function body; `arguments` holds `args`) in the page.
    pub async fn eval(&self, script: &str, args: Vec<Value>) -> Value {
        self.client
            .execute(script, args)
            .await
            .unwrap_or_else(|e| panic!("script failed: {e}\n{script}"))
    }

    /// Every element matching `css` now.
    pub async fn all(&self, css: &str) -> Vec<Element> {
        self.client
            .find_all(Locator::Css(css))
            .await
            .unwrap_or_else(|e| panic!("find {css}: {e}"))
    }

    /// How many elements match `css` now.
    pub async fn count(&self, css: &str) -> usize {
        self.eval(
            "return document.querySelectorAll(arguments[0]).length;",
            vec![json!(css)],
        )
        .await
        .as_u64()
        .unwrap_or(0) as usize
    }

    /// Poll `probe` every 50 ms until it answers `Ok`; after `timeout`, fail with its last
    /// `Err` (what the page showed instead) and the errors the page caught.
    async fn poll<T, F, Fut>(&self, timeout: Duration, probe: F) -> T
    where
        F: Fn() -> Fut,
        Fut: std::future::Future<Output = Result<T, String>>,
    {
        let deadline = Instant::now() + timeout;
        loop {
            match probe().await {
                Ok(v) => return v,
                Err(what) if Instant::now() > deadline => {
                    let errors = self.page_errors().await;
                    panic!("{what} after {timeout:?}; page errors: {errors:?}");
                }
                Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
            }
        }
    }

    /// Wait until `css` matches exactly `n` elements; fail with what it matched instead.
    pub async fn wait_count(&self, css: &str, n: usize, timeout: Duration) {
        self.poll(timeout, || async move {
            match self.count(css).await {
                got if got == n => Ok(()),
                got => Err(format!("`{css}` matched {got} elements, not {n},")),
            }
        })
        .await
    }

    /// The first element matching `css`, waiting for it.
    pub async fn wait_for(&self, css: &str, timeout: Duration) -> Element {
        self.poll(timeout, || async move {
            self.all(css)
                .await
                .into_iter()
                .next()
                .ok_or_else(|| format!("no `{css}`"))
        })
        .await
    }

    /// The text of the first element matching `css` ("" when there is none).
    pub async fn text(&self, css: &str) -> String {
        self.eval(
            "const e = document.querySelector(arguments[0]); return e ? e.textContent.trim() : '';",
            vec![json!(css)],
        )
        .await
        .as_str()
        .unwrap_or_default()
        .to_owned()
    }

    /// Wait until the text of `css` is `want`.
    pub async fn wait_text(&self, css: &str, want: &str, timeout: Duration) {
        let wanted = format!("not {want:?}");
        self.wait_text_where(css, &wanted, |got| got == want, timeout)
            .await;
    }

    /// Wait until the text of `css` contains `part`, and return the whole text.
    pub async fn wait_text_containing(&self, css: &str, part: &str, timeout: Duration) -> String {
        let wanted = format!("without {part:?}");
        self.wait_text_where(css, &wanted, |got| got.contains(part), timeout)
            .await
    }

    /// Wait until the text of `css` passes `ok` (`failing` says how it fails, for the timeout
    /// message), and return it.
    async fn wait_text_where(
        &self,
        css: &str,
        failing: &str,
        ok: impl Fn(&str) -> bool,
        timeout: Duration,
    ) -> String {
        let ok = &ok;
        self.poll(timeout, || async move {
            match self.text(css).await {
                got if ok(&got) => Ok(got),
                got => Err(format!("`{css}` reads {got:?}, {failing},")),
            }
        })
        .await
    }

    /// Scroll the first element matching `css` to the top of the window.
    pub async fn scroll_to(&self, css: &str) {
        self.eval(
            "const e = document.querySelector(arguments[0]); if (e) e.scrollIntoView({block: 'start'});",
            vec![json!(css)],
        )
        .await;
    }

    /// What the page itself caught: uncaught errors and rejected promises it recorded.
    pub async fn page_errors(&self) -> Value {
        self.client
            .execute("return window.causalnavErrors || [];", vec![])
            .await
            .unwrap_or(Value::Null)
    }

    /// The browser console's entries since the last call, as `(level, message)`.
    pub async fn console(&self) -> Vec<(String, String)> {
        let log = self
            .client
            .issue_cmd(BrowserLog)
            .await
            .unwrap_or_else(|e| panic!("read the browser log: {e}"));
        log.as_array()
            .into_iter()
            .flatten()
            .map(|e| {
                (
                    e["level"].as_str().unwrap_or_default().to_owned(),
                    e["message"].as_str().unwrap_or_default().to_owned(),
                )
            })
            .collect()
    }

    /// Write a PNG of the window to `target/ui-screenshots/{name}.png`.
    pub async fn screenshot(&self, name: &str) -> PathBuf {
        let png = self
            .client
            .screenshot()
            .await
            .unwrap_or_else(|e| panic!("screenshot {name}: {e}"));
        let dir = screenshot_dir();
        std::fs::create_dir_all(&dir).expect("create the screenshot folder");
        let path = dir.join(format!("{name}.png"));
        std::fs::write(&path, png).expect("write a screenshot");
        path
    }

    /// End the session and the driver.
    pub async fn close(mut self) {
        let _ = self.client.clone().close().await;
        let _ = self.driver.kill();
        let _ = self.driver.wait();
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.driver.kill();
    }
}

/// `target/ui-screenshots`, under `CARGO_TARGET_DIR` when it is set.
pub fn screenshot_dir() -> PathBuf {
    std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target"))
        .join("ui-screenshots")
}

/// Milliseconds since the epoch of a UTC RFC 3339 time as the server writes it
/// (`YYYY-MM-DDTHH:MM:SS[.fff]Z`), by the civil-date era arithmetic.
pub fn epoch_ms(t: &str) -> Option<i64> {
    let num = |r: std::ops::Range<usize>| t.get(r)?.parse::<i64>().ok();
    let (y, m, d) = (num(0..4)?, num(5..7)?, num(8..10)?);
    let (hh, mm, ss) = (num(11..13)?, num(14..16)?, num(17..19)?);
    let frac = t
        .get(19..)
        .and_then(|r| r.strip_prefix('.'))
        .map(|r| r.trim_end_matches('Z'))
        .and_then(|r| format!("{r:0<3}")[..3].parse::<i64>().ok())
        .unwrap_or(0);
    let (y, m) = if m <= 2 { (y - 1, m + 9) } else { (y, m - 3) };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let doy = (153 * m + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146097 + doe - 719468;
    Some(((days * 24 + hh) * 60 + mm) * 60_000 + ss * 1000 + frac)
}
