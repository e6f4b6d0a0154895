//! The live view end to end: a real `rig up` against the simulator with `rig-bridge` on a
//! private port, and a real WebSocket client (tungstenite) speaking the Foxglove protocol
//! (`foxglove.sdk.v1`, the current name of `foxglove.websocket.v1`): it receives the advertised channels, subscribes to `/rig/state`,
//! checks the messages against the advertised JSON Schema, and lists and sets a parameter
//! through the Parameters protocol (one in bounds, one out of bounds).

use rig_testkit::{instance_name, Child};
use serde_json::{json, Value};
use std::net::TcpStream;
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

type Ws = WebSocket<MaybeTlsStream<TcpStream>>;

fn connect(port: u16, within: Duration) -> Ws {
    let start = Instant::now();
    loop {
        let mut req = format!("ws://127.0.0.1:{port}")
            .into_client_request()
            .unwrap();
        req.headers_mut().insert(
            "Sec-WebSocket-Protocol",
            // The SDK (0.30) speaks the protocol under its current name, foxglove.sdk.v1; the
            // legacy name is offered too, as the Foxglove app does.
            "foxglove.sdk.v1, foxglove.websocket.v1".parse().unwrap(),
        );
        match tungstenite::connect(req) {
            Ok((ws, resp)) => {
                let chosen = resp
                    .headers()
                    .get("Sec-WebSocket-Protocol")
                    .and_then(|v| v.to_str().ok())
                    .map(str::to_string);
                assert!(
                    matches!(
                        chosen.as_deref(),
                        Some("foxglove.sdk.v1" | "foxglove.websocket.v1")
                    ),
                    "subprotocol {chosen:?}"
                );
                if let MaybeTlsStream::Plain(s) = ws.get_ref() {
                    s.set_read_timeout(Some(Duration::from_millis(200)))
                        .unwrap();
                }
                return ws;
            }
            Err(e) => {
                assert!(
                    start.elapsed() < within,
                    "no Foxglove server on port {port}: {e}"
                );
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    }
}

/// The next message (text as JSON, binary as raw bytes) within `timeout`.
fn next(ws: &mut Ws, timeout: Duration) -> Option<Result<Value, Vec<u8>>> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        match ws.read() {
            Ok(Message::Text(t)) => return Some(Ok(serde_json::from_str(t.as_str()).unwrap())),
            Ok(Message::Binary(b)) => return Some(Err(b.to_vec())),
            Ok(_) => {}
            Err(tungstenite::Error::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => panic!("websocket: {e}"),
        }
    }
    None
}

/// Checks `data` against the subset of JSON Schema the logger's schemas use (object
/// properties, integer/number/null/string/array types, fixed-length arrays); every field of
/// the data must be described.
fn validate(schema: &Value, data: &Value, path: &str) -> Result<(), String> {
    let types: Vec<&str> = match &schema["type"] {
        Value::String(s) => vec![s.as_str()],
        Value::Array(a) => a.iter().filter_map(Value::as_str).collect(),
        _ => return Err(format!("{path}: schema has no type")),
    };
    let ok = types.iter().any(|t| match *t {
        "object" => data.is_object(),
        "integer" => data.is_u64() || data.is_i64(),
        "number" => data.is_number(),
        "null" => data.is_null(),
        "string" => data.is_string(),
        "array" => data.is_array(),
        "boolean" => data.is_boolean(),
        _ => false,
    });
    if !ok {
        return Err(format!("{path}: {data} is not of type {types:?}"));
    }
    if let (Some(props), Some(obj)) = (schema["properties"].as_object(), data.as_object()) {
        for (k, v) in obj {
            let s = props
                .get(k)
                .ok_or_else(|| format!("{path}.{k}: not in the schema"))?;
            validate(s, v, &format!("{path}.{k}"))?;
        }
        for k in props.keys() {
            if !obj.contains_key(k) {
                return Err(format!("{path}.{k}: missing from the message"));
            }
        }
    }
    if let (Some(items), Some(arr)) = (schema.get("items"), data.as_array()) {
        if let Some(n) = schema["minItems"].as_u64() {
            if arr.len() as u64 != n {
                return Err(format!("{path}: {} items, schema says {n}", arr.len()));
            }
        }
        for (i, v) in arr.iter().enumerate() {
            validate(items, v, &format!("{path}[{i}]"))?;
        }
    }
    Ok(())
}

fn send(ws: &mut Ws, v: Value) {
    ws.send(Message::text(v.to_string())).unwrap();
}

/// The `parameterValues` answer with id `id`, as name → value.
fn parameter_values(ws: &mut Ws, id: &str) -> Vec<(String, Value)> {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(10) {
        if let Some(Ok(v)) = next(ws, Duration::from_millis(500)) {
            if v["op"] == "parameterValues" && v["id"] == id {
                return v["parameters"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|p| (p["name"].as_str().unwrap().to_string(), p["value"].clone()))
                    .collect();
            }
        }
    }
    panic!("no parameterValues answer for {id}");
}

/// `rig up`, stopped with SIGTERM however the test ends (its children stop with it).
struct Up(Child);

impl Drop for Up {
    fn drop(&mut self) {
        self.0.terminate(Duration::from_secs(10));
    }
}

#[test]
fn a_foxglove_client_sees_every_topic_subscribes_and_tunes() {
    let inst = instance_name("fox");
    let port = 20_000 + (std::process::id() % 20_000) as u16;
    let addr = format!("127.0.0.1:{port}");
    // The logs of this run go to a directory of its own.
    let dir = rig_testkit::fresh_dir("rig-bridge-e2e");
    let rig = dir.join("gymnast.toml");
    let text = rig_model::config::GYMNAST_TOML.replace(
        "directory = \"logs\"",
        &format!("directory = {:?}", dir.join("logs").display().to_string()),
    );
    std::fs::write(&rig, text).unwrap();
    let rig = rig.display().to_string();
    let _up = Up(Child::start(
        "rig",
        &[
            "--instance",
            &inst,
            "up",
            "--rig",
            &rig,
            "--seconds",
            "90",
            "--foxglove",
            &addr,
        ],
    ));
    let mut ws = connect(port, Duration::from_secs(30));

    // serverInfo, then the advertised channels.
    let mut channels: Vec<Value> = Vec::new();
    let mut info = None;
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(10) && (info.is_none() || channels.len() < 12) {
        if let Some(Ok(v)) = next(&mut ws, Duration::from_millis(500)) {
            match v["op"].as_str() {
                Some("serverInfo") => info = Some(v),
                Some("advertise") => channels.extend(v["channels"].as_array().unwrap().clone()),
                _ => {}
            }
        }
    }
    let info = info.expect("serverInfo");
    let caps: Vec<&str> = info["capabilities"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    assert!(caps.contains(&"parameters"), "capabilities {caps:?}");
    let topics: Vec<&str> = channels
        .iter()
        .filter_map(|c| c["topic"].as_str())
        .collect();
    for t in [
        "/rig/measurement",
        "/rig/state",
        "/rig/command",
        "/rig/actuation",
        "/rig/safety",
        "/rig/heartbeat",
        "/rig/truth",
        "/rig/params",
        "/rig/latency/controller",
    ] {
        assert!(topics.contains(&t), "{t} not advertised: {topics:?}");
    }
    let state = channels
        .iter()
        .find(|c| c["topic"] == "/rig/state")
        .unwrap()
        .clone();
    assert_eq!(state["encoding"], "json");
    assert_eq!(state["schemaName"], "rig.State");
    assert_eq!(state["schemaEncoding"], "jsonschema");
    let schema: Value = serde_json::from_str(state["schema"].as_str().unwrap()).unwrap();

    // Subscribe to /rig/state: binary messageData frames (opcode 1, subscription id, time).
    send(
        &mut ws,
        json!({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": state["id"]}]}),
    );
    let mut got = 0;
    let start = Instant::now();
    while got < 20 && start.elapsed() < Duration::from_secs(20) {
        if let Some(Err(b)) = next(&mut ws, Duration::from_millis(500)) {
            assert_eq!(b[0], 1, "messageData opcode");
            assert_eq!(u32::from_le_bytes(b[1..5].try_into().unwrap()), 7);
            let msg: Value = serde_json::from_slice(&b[13..]).unwrap();
            validate(&schema, &msg, "rig.State").unwrap();
            got += 1;
        }
    }
    assert!(got >= 20, "only {got} /rig/state messages in 20 s");
    send(
        &mut ws,
        json!({"op": "unsubscribe", "subscriptionIds": [7]}),
    );

    // Parameters: list (the owners answer once they run), set in bounds, set out of bounds.
    let key = "controller.balance.lqr_r";
    let mut listed = Vec::new();
    let start = Instant::now();
    while !listed.iter().any(|(n, _): &(String, Value)| n == key) {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "{key} never listed: {listed:?}"
        );
        send(
            &mut ws,
            json!({"op": "getParameters", "parameterNames": [], "id": "list"}),
        );
        listed = parameter_values(&mut ws, "list");
        std::thread::sleep(Duration::from_millis(300));
    }
    assert!(listed.iter().any(|(n, _)| n == "safety.torque_limit_nm"));
    send(
        &mut ws,
        json!({"op": "setParameters", "parameters": [{"name": key, "value": 2.0}], "id": "in"}),
    );
    let set = parameter_values(&mut ws, "in");
    assert_eq!(set.len(), 1, "{set:?}");
    assert_eq!((set[0].0.as_str(), set[0].1.as_f64()), (key, Some(2.0)));
    send(
        &mut ws,
        json!({"op": "setParameters", "parameters": [{"name": key, "value": 1000.0}], "id": "out"}),
    );
    // Refused: the status names the bound, and the value in force is still 2.
    let mut status = None;
    let mut answer = None;
    let start = Instant::now();
    while (status.is_none() || answer.is_none()) && start.elapsed() < Duration::from_secs(10) {
        if let Some(Ok(v)) = next(&mut ws, Duration::from_millis(500)) {
            if v["op"] == "status" {
                status = v["message"].as_str().map(str::to_string);
            } else if v["op"] == "parameterValues" && v["id"] == "out" {
                answer = Some(v["parameters"][0]["value"].clone());
            }
        }
    }
    let status = status.expect("a refusal status");
    assert!(status.contains("max = 10"), "{status}");
    assert_eq!(answer.and_then(|v| v.as_f64()), Some(2.0));
    // A malformed message gets an error status, and the connection goes on.
    ws.send(Message::text("{not json")).unwrap();
    send(
        &mut ws,
        json!({"op": "getParameters", "parameterNames": [key], "id": "after"}),
    );
    let after = parameter_values(&mut ws, "after");
    assert_eq!(after.len(), 1, "{after:?}");
    assert_eq!(after[0].1.as_f64(), Some(2.0));
    drop(ws);
}
