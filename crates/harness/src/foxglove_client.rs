//! A Foxglove WebSocket client that subscribes to every channel `rig-bridge` advertises and
//! takes everything it is sent, as a Foxglove app showing every topic would: the load `rig bench
//! --ab-foxglove` puts on a running stack. Protocol `foxglove.sdk.v1` (the legacy name
//! `foxglove.websocket.v1` is offered too, as the app does); tungstenite, plain TCP.

use serde_json::{json, Value};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

type Ws = WebSocket<MaybeTlsStream<TcpStream>>;

/// A free TCP port on 127.0.0.1 for a harness stack's `rig-bridge` (many may run at once), and
/// the `--foxglove` arguments that put the bridge there.
pub fn bridge_args() -> Result<(u16, Vec<String>), String> {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map_err(|e| format!("no free TCP port for rig-bridge: {e}"))?
        .port();
    Ok((port, vec!["--foxglove".into(), format!("127.0.0.1:{port}")]))
}

/// What the client received.
#[derive(Debug, Clone, Default)]
pub struct Streamed {
    /// Channels advertised (and subscribed to).
    pub channels: usize,
    /// `messageData` frames and their bytes.
    pub messages: u64,
    pub bytes: u64,
    /// Why it stopped early, if it did (the bridge went away, a protocol error).
    pub error: Option<String>,
}

/// A client streaming on its own thread until [`StreamingClient::stop`].
pub struct StreamingClient {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Streamed>>,
}

impl StreamingClient {
    /// Connects to `127.0.0.1:port` (retrying until `within`: the bridge may still be
    /// starting) and subscribes to every channel from then on.
    pub fn start(port: u16, within: Duration) -> Result<Self, String> {
        let ws = connect(port, within)?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("foxglove-client".into())
            .spawn(move || stream(ws, &flag))
            .map_err(|e| format!("cannot start the client thread: {e}"))?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }

    /// Stops and says what was received.
    pub fn stop(mut self) -> Streamed {
        self.stop.store(true, Ordering::Relaxed);
        self.thread
            .take()
            .and_then(|t| t.join().ok())
            .unwrap_or_default()
    }
}

impl Drop for StreamingClient {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn connect(port: u16, within: Duration) -> Result<Ws, String> {
    let start = Instant::now();
    loop {
        let mut req = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .map_err(|e| e.to_string())?;
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            tungstenite::http::HeaderValue::from_static("foxglove.sdk.v1, foxglove.websocket.v1"),
        );
        match tungstenite::connect(req) {
            Ok((ws, _)) => {
                if let MaybeTlsStream::Plain(s) = ws.get_ref() {
                    // Wakes the reader to look at the stop flag.
                    let _ = s.set_read_timeout(Some(Duration::from_millis(100)));
                }
                return Ok(ws);
            }
            Err(e) if start.elapsed() >= within => {
                return Err(format!("no Foxglove server on 127.0.0.1:{port}: {e}"))
            }
            Err(_) => std::thread::sleep(Duration::from_millis(100)),
        }
    }
}

fn stream(mut ws: Ws, stop: &AtomicBool) -> Streamed {
    let mut got = Streamed::default();
    let mut next_id = 1u64;
    while !stop.load(Ordering::Relaxed) {
        match ws.read() {
            Ok(Message::Text(t)) => {
                let Ok(v) = serde_json::from_str::<Value>(t.as_str()) else {
                    continue;
                };
                if v["op"] != "advertise" {
                    continue;
                }
                let subs: Vec<Value> = v["channels"]
                    .as_array()
                    .into_iter()
                    .flatten()
                    .filter_map(|c| c["id"].as_u64())
                    .map(|cid| {
                        next_id += 1;
                        json!({"id": next_id, "channelId": cid})
                    })
                    .collect();
                got.channels += subs.len();
                let msg = json!({"op": "subscribe", "subscriptions": subs});
                if let Err(e) = ws.send(Message::text(msg.to_string())) {
                    got.error = Some(format!("subscribe: {e}"));
                    break;
                }
            }
            Ok(Message::Binary(b)) => {
                // Opcode 1: messageData.
                if b.first() == Some(&1) {
                    got.messages += 1;
                    got.bytes += b.len() as u64;
                }
            }
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => {
                got.error = Some(e.to_string());
                break;
            }
        }
    }
    let _ = ws.close(None);
    got
}
