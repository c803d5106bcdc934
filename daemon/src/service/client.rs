//! A small HTTP/1.1 client for the daemon's local API: what `audio2rig status` asks, and what the
//! end-to-end tests and benches send (any method, extra headers such as Content-Type or Origin,
//! a body, another Host). One request per connection (`Connection: close`); a chunked answer is
//! dechunked.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::time::Duration;

/// One request to the API.
#[derive(Debug, Clone)]
pub struct Request<'a> {
    pub method: &'a str,
    /// The request target, with its query (`/preview?character=sam`).
    pub path: &'a str,
    /// The Host header; `None`: loopback's name (`localhost:<port>`), the only one the API
    /// answers unless allow_remote, or the address itself when it is not loopback.
    pub host: Option<&'a str>,
    /// Sent as `Authorization: Bearer <token>`.
    pub token: Option<&'a str>,
    /// Further header lines, as (name, value).
    pub headers: &'a [(&'a str, &'a str)],
    /// With `Content-Length` (sent whenever there is a body or the method is not GET).
    pub body: &'a [u8],
    /// For the connection, and then for each read and write.
    pub timeout: Duration,
}

impl<'a> Request<'a> {
    /// `method path` with no body, no token and a 10 s timeout.
    pub fn new(method: &'a str, path: &'a str) -> Request<'a> {
        Request {
            method,
            path,
            host: None,
            token: None,
            headers: &[],
            body: b"",
            timeout: Duration::from_secs(10),
        }
    }
}

/// The answer: its status code, its head (status line and headers) and its body (dechunked).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Response {
    pub status: u16,
    pub head: String,
    pub body: String,
}

impl Response {
    /// The value of header `name` (case-insensitive), if the answer has it.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.head.lines().skip(1).find_map(|line| {
            let (n, v) = line.split_once(':')?;
            n.trim().eq_ignore_ascii_case(name).then(|| v.trim())
        })
    }
}

/// Sends `request` to `address` and reads the whole answer.
pub fn send(address: SocketAddr, request: &Request) -> std::io::Result<Response> {
    let mut stream = TcpStream::connect_timeout(&address, request.timeout)?;
    stream.set_read_timeout(Some(request.timeout))?;
    stream.set_write_timeout(Some(request.timeout))?;
    let host = match request.host {
        Some(h) => h.to_string(),
        None if address.ip().is_loopback() => format!("localhost:{}", address.port()),
        None => address.to_string(),
    };
    let mut head = format!(
        "{} {} HTTP/1.1\r\nHost: {host}\r\n",
        request.method, request.path
    );
    if let Some(t) = request.token {
        head.push_str(&format!("Authorization: Bearer {t}\r\n"));
    }
    for (name, value) in request.headers {
        head.push_str(&format!("{name}: {value}\r\n"));
    }
    if !request.body.is_empty() || request.method != "GET" {
        head.push_str(&format!("Content-Length: {}\r\n", request.body.len()));
    }
    head.push_str("Connection: close\r\n\r\n");
    stream.write_all(head.as_bytes())?;
    stream.write_all(request.body)?;
    let mut raw = Vec::new();
    stream.read_to_end(&mut raw)?;
    parse_response(&String::from_utf8_lossy(&raw))
}

/// A minimal HTTP/1.1 GET over loopback (the status command's only request).
pub fn get(
    address: SocketAddr,
    path: &str,
    token: Option<&str>,
    timeout: Duration,
) -> std::io::Result<(u16, String)> {
    let response = send(
        address,
        &Request {
            token,
            timeout,
            ..Request::new("GET", path)
        },
    )?;
    Ok((response.status, response.body))
}

fn parse_response(text: &str) -> std::io::Result<Response> {
    let (head, body) = text
        .split_once("\r\n\r\n")
        .ok_or_else(|| std::io::Error::other("not an HTTP response"))?;
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .ok_or_else(|| std::io::Error::other("no status code"))?;
    let chunked = head.lines().any(|l| {
        l.to_ascii_lowercase()
            .starts_with("transfer-encoding: chunked")
    });
    let body = if chunked {
        dechunk(body)
    } else {
        body.to_string()
    };
    Ok(Response {
        status,
        head: head.to_string(),
        body,
    })
}

fn dechunk(mut body: &str) -> String {
    let mut out = String::new();
    while let Some((size, rest)) = body.split_once("\r\n") {
        let Ok(n) = usize::from_str_radix(size.trim(), 16) else {
            break;
        };
        if n == 0 || rest.len() < n {
            break;
        }
        out.push_str(&rest[..n]);
        body = rest[n..].trim_start_matches("\r\n");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::net::TcpListener;

    /// Serves one connection with `answer`; returns what the client sent.
    fn serve_once(answer: &'static str) -> (SocketAddr, std::thread::JoinHandle<String>) {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let address = listener.local_addr().unwrap();
        let server = std::thread::spawn(move || {
            let (mut s, _) = listener.accept().unwrap();
            let mut got = Vec::new();
            let mut buf = [0u8; 4096];
            while !String::from_utf8_lossy(&got).contains("\r\n\r\n") {
                let n = s.read(&mut buf).unwrap();
                got.extend_from_slice(&buf[..n]);
            }
            let text = String::from_utf8_lossy(&got).into_owned();
            let length: usize = text
                .lines()
                .find_map(|l| l.strip_prefix("Content-Length: "))
                .map_or(0, |n| n.trim().parse().unwrap());
            let head_len = text.find("\r\n\r\n").unwrap() + 4;
            while got.len() < head_len + length {
                let n = s.read(&mut buf).unwrap();
                got.extend_from_slice(&buf[..n]);
            }
            s.write_all(answer.as_bytes()).unwrap();
            String::from_utf8_lossy(&got).into_owned()
        });
        (address, server)
    }

    #[test]
    fn sends_method_headers_and_body_and_reads_a_chunked_answer() {
        let (address, server) = serve_once(
            "HTTP/1.1 201 Created\r\nTransfer-Encoding: chunked\r\nX-A: b\r\n\r\n3\r\nabc\r\n2\r\nde\r\n0\r\n\r\n",
        );
        let response = send(
            address,
            &Request {
                token: Some("t0k"),
                headers: &[("Content-Type", "audio/wav"), ("Origin", "https://x")],
                body: b"RIFF",
                ..Request::new("POST", "/preview?character=sam")
            },
        )
        .unwrap();
        assert_eq!((response.status, response.body.as_str()), (201, "abcde"));
        assert_eq!(response.header("x-a"), Some("b"));
        let sent = server.join().unwrap();
        let port = address.port();
        assert_eq!(
            sent,
            format!(
                "POST /preview?character=sam HTTP/1.1\r\nHost: localhost:{port}\r\n\
                 Authorization: Bearer t0k\r\nContent-Type: audio/wav\r\nOrigin: https://x\r\n\
                 Content-Length: 4\r\nConnection: close\r\n\r\nRIFF"
            )
        );
    }

    #[test]
    fn get_sends_no_length_and_another_host_when_asked() {
        let (address, server) = serve_once("HTTP/1.1 421 Misdirected Request\r\n\r\nno");
        let response = send(
            address,
            &Request {
                host: Some("evil.example:7450"),
                ..Request::new("GET", "/status")
            },
        )
        .unwrap();
        assert_eq!((response.status, response.body.as_str()), (421, "no"));
        assert_eq!(
            server.join().unwrap(),
            "GET /status HTTP/1.1\r\nHost: evil.example:7450\r\nConnection: close\r\n\r\n"
        );
    }
}
