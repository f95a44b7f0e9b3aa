//! A minimal HTTP/1.1 keep-alive client for the load generator's `raw`
//! modes: one TCP connection, one request in flight, the request written
//! with one `write`, the answer read by its `Content-Length`. Written here
//! rather than taken from a crate because the point is to spend as little
//! of the two shared cores on the client as `wrk` would (ureq with
//! `serde_json::Value` bodies costs ~200 µs of client CPU per request,
//! BENCHMARKS.md), and every client crate on the registry does more per
//! request (pools, redirects, header maps). It speaks only what
//! `scantag serve` answers: `Content-Length` bodies, no chunking.

use std::io::{self, Read, Write};
use std::net::TcpStream;

/// One keep-alive connection.
pub struct RawConn {
    stream: TcpStream,
    host: String,
    out: Vec<u8>,
    buf: Vec<u8>,
}

fn bad(what: impl Into<String>) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, what.into())
}

impl RawConn {
    /// Connects to `http://HOST:PORT` (a trailing path is ignored).
    pub fn connect(url: &str) -> io::Result<RawConn> {
        let host = url
            .strip_prefix("http://")
            .ok_or_else(|| bad(format!("not an http:// URL: {url}")))?
            .split('/')
            .next()
            .unwrap_or_default()
            .to_string();
        let stream = TcpStream::connect(&host)?;
        stream.set_nodelay(true)?;
        Ok(RawConn {
            stream,
            host,
            out: Vec::with_capacity(4096),
            buf: Vec::with_capacity(16 << 10),
        })
    }

    /// Sends one request and reads its answer: (status, body).
    pub fn request(&mut self, method: &str, path: &str, body: &[u8]) -> io::Result<(u16, Vec<u8>)> {
        self.out.clear();
        write!(
            self.out,
            "{method} {path} HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n",
            self.host,
            body.len()
        )?;
        self.out.extend_from_slice(body);
        self.stream.write_all(&self.out)?;
        self.read_response()
    }

    fn fill(&mut self) -> io::Result<()> {
        let mut chunk = [0u8; 16 << 10];
        let n = self.stream.read(&mut chunk)?;
        if n == 0 {
            return Err(io::Error::new(
                io::ErrorKind::UnexpectedEof,
                "the daemon closed the connection",
            ));
        }
        self.buf.extend_from_slice(&chunk[..n]);
        Ok(())
    }

    fn read_response(&mut self) -> io::Result<(u16, Vec<u8>)> {
        let head_end = loop {
            if let Some(i) = self.buf.windows(4).position(|w| w == b"\r\n\r\n") {
                break i + 4;
            }
            if self.buf.len() > 64 << 10 {
                return Err(bad("response head over 64 KiB"));
            }
            self.fill()?;
        };
        let head = std::str::from_utf8(&self.buf[..head_end]).map_err(|_| bad("non-UTF-8 head"))?;
        let mut lines = head.split("\r\n");
        let status: u16 = lines
            .next()
            .and_then(|l| l.split(' ').nth(1))
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| bad(format!("bad status line in {head:?}")))?;
        let len: usize = lines
            .filter_map(|l| l.split_once(':'))
            .find(|(k, _)| k.trim().eq_ignore_ascii_case("content-length"))
            .and_then(|(_, v)| v.trim().parse().ok())
            .ok_or_else(|| bad(format!("no Content-Length in {head:?}")))?;
        while self.buf.len() < head_end + len {
            self.fill()?;
        }
        let body = self.buf[head_end..head_end + len].to_vec();
        self.buf.drain(..head_end + len);
        Ok((status, body))
    }
}
