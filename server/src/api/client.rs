//! A minimal HTTP/1.1 client for the API's own tools and tests (`af-server report`, the end-to-end
//! tests): GET over a plain TCP socket, no TLS, `Connection: close`. Not a general client.

use std::io::{self, Read, Write};
use std::net::TcpStream;
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("API at {addr}: {source}")]
    Io { addr: String, source: io::Error },
    #[error("GET {path}: malformed HTTP response ({reason})")]
    Malformed { path: String, reason: &'static str },
    #[error("GET {path}: HTTP {status}: {body}")]
    Status { path: String, status: String, body: String },
}

/// GETs `path` from `addr` (host:port) and returns the body of a 200 response.
pub fn get(addr: &str, path: &str) -> Result<String, ClientError> {
    let io_err = |source| ClientError::Io { addr: addr.to_string(), source };
    let mut s = TcpStream::connect(addr).map_err(io_err)?;
    s.set_read_timeout(Some(Duration::from_secs(30))).map_err(io_err)?;
    write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nAccept: */*\r\n\r\n").map_err(io_err)?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).map_err(io_err)?;
    let text = String::from_utf8_lossy(&raw);
    let malformed = |reason| ClientError::Malformed { path: path.to_string(), reason };
    let (head, body) = text.split_once("\r\n\r\n").ok_or_else(|| malformed("no end of headers"))?;
    let status = head.split_whitespace().nth(1).unwrap_or("").to_string();
    let body = if head.to_ascii_lowercase().contains("transfer-encoding: chunked") {
        dechunk(body).ok_or_else(|| malformed("bad chunked body"))?
    } else {
        body.to_string()
    };
    if status != "200" {
        return Err(ClientError::Status { path: path.to_string(), status, body });
    }
    Ok(body)
}

fn dechunk(mut body: &str) -> Option<String> {
    let mut out = String::new();
    loop {
        let (size, rest) = body.split_once("\r\n")?;
        let n = usize::from_str_radix(size.trim(), 16).ok()?;
        if n == 0 {
            return Some(out);
        }
        out.push_str(rest.get(..n)?);
        body = rest.get(n + 2..).unwrap_or("");
    }
}
