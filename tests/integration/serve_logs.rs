//! `causalnav serve` logs in text form carry no terminal colour codes when stdout is not a
//! terminal (a pipe here, a file or a log collector in production).
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};

#[test]
fn text_logs_into_a_pipe_have_no_ansi_escapes() {
    let dir = tempfile::tempdir().unwrap();
    let url = format!("sqlite:{}", dir.path().join("logs.db").display());
    let mut child = Command::new(env!("CARGO_BIN_EXE_causalnav"))
        .args([
            "serve",
            "--database-url",
            &url,
            "--rest-addr",
            "127.0.0.1:0",
            "--grpc-addr",
            "127.0.0.1:0",
            "--log-format",
            "text",
            "--insecure-no-auth",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn causalnav serve");
    let stdout = child.stdout.take().expect("stdout");
    let mut seen = Vec::new();
    for line in BufReader::new(stdout).lines() {
        let line = line.expect("read serve output");
        let serving = line.contains("causalnav serving");
        seen.push(line);
        if serving {
            break;
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(
        seen.iter().any(|l| l.contains("causalnav serving")),
        "serve never said it was serving: {seen:?}"
    );
    for l in &seen {
        assert!(!l.contains('\u{1b}'), "escape code in {l:?}");
    }
}
