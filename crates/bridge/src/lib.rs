//! `rig-bridge`: the live view. Serves the Foxglove WebSocket protocol
//! (`foxglove.websocket.v1`, through the Foxglove SDK) on `live.foxglove` (default
//! `127.0.0.1:8765`, `--foxglove ADDR|off`).
//!
//! - **Every bus topic** is a channel named and described as in the MCAP files (`/rig/state`,
//!   schema `rig.State`, `jsonschema`, JSON messages from `rig_record::schema`): one Foxglove
//!   layout (docs/foxglove-layout.json) works live and on recordings.
//! - **Not on the control path.** Normal scheduling, no memory locking. Every topic is read
//!   with a [`rig_bus::Bus::reader`] on the bridge's own timer (publishers pay no notification
//!   for it), and a reader that falls behind loses its oldest samples, never holds up a
//!   publisher. A message is encoded only while some client subscribes to its channel.
//! - **Slow clients** are decimated per client by the SDK: each client has its own bounded
//!   queue (`--backlog`, messages), and a full queue drops its oldest messages for that client
//!   only.
//! - **Parameters**: Foxglove's Parameters panel lists and sets the rig file's run-time
//!   parameters through `rig/param/request` (the owner checks the bounds; a refusal is sent to
//!   the client as an error naming the bound, and the panel shows the value in force).
//! - **Operator**: services `/rig/disarm` and `/rig/estop` send the operator request on
//!   `rig/operator` and answer with the supervisor's reply; `/rig/arm` is refused unless the
//!   rig file says `live.remote_arm = true` (arming is a local act: `rig arm`).

use foxglove::remote_common::{
    AnyClient, GetParametersResponder, Parameter, ParameterHandler, ParameterValue,
    SetParametersResponder,
};
use foxglove::websocket::service::{Request, Responder, Service, ServiceSchema};
use foxglove::{ChannelBuilder, PartialMetadata, RawChannel, Schema, WebSocketServer};
use rig_bus::msg::*;
use rig_bus::params::ParamClient;
use rig_bus::process::{CommonArgs, Node};
use rig_bus::rt::RealtimeRequest;
use rig_bus::topic::{latency_service, Topic};
use rig_bus::{now_ns, Sub};
use rig_model::RigFile;
use rig_record::schema::{JsonWriter, Logged, SchemaBuilder};
use rig_record::sink::mcap_topic;
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::mpsc::{channel, Sender};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The first line of `rig-bridge --help`.
pub const ABOUT: &str =
    "Foxglove WebSocket live view: every topic, run-time parameters, remote disarm / e-stop";

#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub common: CommonArgs,
    /// Address to serve on, HOST:PORT, or "off" (default: the rig file's live.foxglove,
    /// shipped 127.0.0.1:8765).
    #[arg(long, value_name = "ADDR|off")]
    pub foxglove: Option<String>,
    /// Messages queued per client before its oldest are dropped (a slow client is decimated,
    /// the others are not).
    #[arg(long, default_value_t = 1024, value_parser = clap::value_parser!(u32).range(16..=1_000_000))]
    pub backlog: u32,
    /// How often the bus is read, ms.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u32).range(1..=1000))]
    pub period_ms: u32,
}

/// The address to serve on: None for "off".
pub fn parse_addr(s: &str) -> rig_bus::Result<Option<SocketAddr>> {
    if s == "off" {
        return Ok(None);
    }
    s.parse().map(Some).map_err(|_| {
        format!("--foxglove: expected HOST:PORT with an IP address (e.g. 127.0.0.1:8765) or off, got {s:?}").into()
    })
}

/// One bus topic forwarded to one Foxglove channel.
trait Forward {
    /// Forwards what arrived since the last call; returns how many messages were read.
    fn pump(&mut self, buf: &mut Vec<u8>, wall_offset_ns: i64) -> usize;
}

struct Fwd<T: Logged> {
    sub: Sub<T>,
    channel: Arc<RawChannel>,
}

/// The channel of a service, as the logger registers it in the MCAP files.
fn channel_for<T: Logged + Default>(service: &str) -> rig_bus::Result<Arc<RawChannel>> {
    let schema = Schema::new(T::SCHEMA, "jsonschema", SchemaBuilder::schema_of::<T>());
    ChannelBuilder::new(mcap_topic(service))
        .message_encoding("json")
        .schema(schema)
        .add_metadata("service", service)
        .build_raw()
        .map_err(|e| format!("cannot create channel {service}: {e}").into())
}

fn forward<T: Logged + Default>(
    bus: &rig_bus::Bus,
    service: &str,
    buffer: usize,
) -> rig_bus::Result<Box<dyn Forward>> {
    let sub = bus.reader_named::<T>(service, buffer)?;
    Ok(Box::new(Fwd {
        sub,
        channel: channel_for::<T>(service)?,
    }))
}

impl<T: Logged> Forward for Fwd<T> {
    fn pump(&mut self, buf: &mut Vec<u8>, wall_offset_ns: i64) -> usize {
        let channel = &self.channel;
        if !channel.has_sinks() {
            // Nobody subscribes: read (so the buffer does not hold stale samples) and drop.
            return self.sub.drain(|_| {});
        }
        self.sub.drain(|m| {
            JsonWriter::write(m, buf);
            let origin = m.origin_ns();
            let log_time = (origin != 0).then(|| (origin as i64 + wall_offset_ns).max(0) as u64);
            channel.log_with_meta(buf, PartialMetadata { log_time });
        })
    }
}

/// CLOCK_REALTIME − CLOCK_MONOTONIC, ns: message times are monotonic, Foxglove's wall-clock.
fn wall_offset_ns() -> i64 {
    let wall = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    wall - now_ns() as i64
}

/// What the SDK's threads hand to the bus thread (iceoryx2 ports stay on the thread that made
/// them).
enum Ask {
    Operator {
        request: u8,
        responder: Responder,
    },
    Get {
        names: Vec<String>,
        responder: GetParametersResponder,
    },
    Set {
        client: AnyClient,
        params: Vec<Parameter>,
        responder: SetParametersResponder,
    },
}

struct ParamsHandler(std::sync::Mutex<Sender<Ask>>);

impl ParamsHandler {
    fn send(&self, ask: Ask) {
        if let Ok(tx) = self.0.lock() {
            // The bus thread is gone only while the bridge stops.
            let _ = tx.send(ask);
        }
    }
}

impl ParameterHandler for ParamsHandler {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        self.send(Ask::Get { names, responder });
    }

    fn set(
        &self,
        client: AnyClient,
        params: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        self.send(Ask::Set {
            client,
            params,
            responder,
        });
    }
}

/// JSON Schema of the operator services' answer.
const ANSWER_SCHEMA: &str =
    r#"{"type":"object","properties":{"success":{"type":"boolean"},"message":{"type":"string"}}}"#;

fn operator_services(tx: &Sender<Ask>) -> Vec<Service> {
    let schema = ServiceSchema::new("rig.OperatorRequest")
        .with_request(
            "json",
            Schema::new("rig.Empty", "jsonschema", br#"{"type":"object"}"#.to_vec()),
        )
        .with_response(
            "json",
            Schema::new(
                "rig.OperatorAnswer",
                "jsonschema",
                ANSWER_SCHEMA.as_bytes().to_vec(),
            ),
        );
    [
        ("/rig/disarm", operator::DISARM),
        ("/rig/estop", operator::ESTOP),
        ("/rig/arm", operator::ARM),
    ]
    .into_iter()
    .map(|(name, request)| {
        let tx = std::sync::Mutex::new(tx.clone());
        Service::builder(name, schema.clone()).handler(OperatorHandler { tx, request })
    })
    .collect()
}

struct OperatorHandler {
    tx: std::sync::Mutex<Sender<Ask>>,
    request: u8,
}

impl foxglove::websocket::service::Handler for OperatorHandler {
    fn call(&self, _request: Request, responder: Responder) {
        // The request's payload carries nothing we need: any (or no) JSON is fine.
        if let Ok(tx) = self.tx.lock() {
            let _ = tx.send(Ask::Operator {
                request: self.request,
                responder,
            });
        }
    }
}

fn answer_json(success: bool, message: &str) -> Vec<u8> {
    serde_json::json!({ "success": success, "message": message })
        .to_string()
        .into_bytes()
}

/// A set from a client waiting for its owners' answers.
struct PendingSet {
    client: AnyClient,
    responder: SetParametersResponder,
    /// Request id → key.
    ids: Vec<(u64, String)>,
    done: Vec<Parameter>,
    since: Instant,
}

/// How long a request waits for the stack's answer before the client is told there was none.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);

fn number(p: &Parameter) -> Option<f64> {
    match &p.value {
        Some(ParameterValue::Float64(x)) => Some(*x),
        Some(ParameterValue::Integer(i)) => Some(*i as f64),
        _ => None,
    }
}

fn param_of(e: &ParamEvent) -> Parameter {
    Parameter::float64(e.key.as_str(), e.value)
}

pub fn run(args: Args) -> rig_bus::Result<()> {
    let rig = RigFile::load(args.common.rig.as_deref())?;
    let addr_text = args.foxglove.clone().unwrap_or(rig.live.foxglove.clone());
    let Some(addr) = parse_addr(&addr_text)? else {
        eprintln!("rig-bridge: live view off (--foxglove off / live.foxglove = \"off\")");
        return Ok(());
    };
    // Normal scheduling, no mlockall: the bridge is not on the control path.
    let mut node = Node::start(
        ProcessKind::Bridge,
        &args.common,
        &RealtimeRequest::default(),
        rig.timing.heartbeat_period_ms,
    )?;
    let bus = &node.bus;
    let mut topics: Vec<Box<dyn Forward>> = vec![
        forward::<Measurement>(bus, Measurement::NAME, 256)?,
        forward::<State>(bus, State::NAME, 256)?,
        forward::<Command>(bus, Command::NAME, 256)?,
        forward::<Actuation>(bus, Actuation::NAME, 256)?,
        forward::<SafetyEvent>(bus, SafetyEvent::NAME, 64)?,
        forward::<OperatorRequest>(bus, OperatorRequest::NAME, 16)?,
        forward::<Truth>(bus, Truth::NAME, 256)?,
        forward::<Heartbeat>(bus, Heartbeat::NAME, 128)?,
        forward::<IoStatus>(bus, IoStatus::NAME, 16)?,
        forward::<Lifecycle>(bus, Lifecycle::NAME, 64)?,
    ];
    for p in ProcessKind::STACK {
        topics.push(forward::<LatencySnapshot>(bus, &latency_service(p), 16)?);
    }
    let params_channel = channel_for::<ParamEvent>(ParamEvent::NAME)?;
    let mut params = ParamClient::new(bus, ProcessKind::Bridge)?;
    let operators = bus.publisher::<OperatorRequest>()?;
    // Answers to our operator requests (the forwarded reader is the channel's own).
    let safety = bus.reader::<SafetyEvent>(64)?;

    let (tx, rx) = channel::<Ask>();
    let start = || {
        WebSocketServer::new()
            .name("rig-bridge")
            .bind(addr.ip().to_string(), addr.port())
            .message_backlog_size(args.backlog as usize)
            .supported_encodings(["json"])
            .parameter_handler(Arc::new(ParamsHandler(std::sync::Mutex::new(tx.clone()))))
            .services(operator_services(&tx))
            .start_blocking()
    };
    // A port in use (another stack's live view) is said once and tried again every few
    // seconds: exiting would only have `rig up` restart us into the same wall.
    let mut said = false;
    let server = loop {
        match start() {
            Ok(s) => break s,
            Err(e) => {
                if !said {
                    eprintln!(
                        "rig-bridge: cannot serve Foxglove on {addr}: {e}; retrying every 2 s"
                    );
                    said = true;
                }
                let until = Instant::now() + Duration::from_secs(2);
                while Instant::now() < until {
                    if !node.running() {
                        return Ok(());
                    }
                    std::thread::sleep(Duration::from_millis(20));
                    node.tick(now_ns(), 0, 0, 0, &mut []);
                }
            }
        }
    };
    eprintln!(
        "rig-bridge: Foxglove live view on ws://{addr} (open it in Foxglove: Open connection → \
         Foxglove WebSocket); remote arming {}",
        if rig.live.remote_arm {
            "allowed (live.remote_arm)"
        } else {
            "refused (arm with `rig arm`)"
        }
    );

    let mut state = BridgeState {
        cache: HashMap::new(),
        expected: rig.runtime_params().len(),
        pending_sets: Vec::new(),
        pending_ops: Vec::new(),
        next_op_id: now_ns() | 1,
        remote_arm: rig.live.remote_arm,
        last_list: None,
    };
    let period = Duration::from_millis(u64::from(args.period_ms));
    let mut buf = Vec::with_capacity(16 * 1024);
    let mut cycles = 0u64;
    let offset = wall_offset_ns();
    while node.running() {
        std::thread::sleep(period);
        for t in topics.iter_mut() {
            t.pump(&mut buf, offset);
        }
        state.refresh_list(&mut params);
        state.take_param_events(&params, &params_channel, &server, &mut buf, offset);
        state.take_safety(&safety);
        while let Ok(ask) = rx.try_recv() {
            state.handle(ask, &mut params, &operators);
        }
        state.expire();
        cycles += 1;
        let now = now_ns();
        node.tick(now, cycles, 0, 0, &mut []);
    }
    server.stop().wait_blocking();
    Ok(())
}

struct BridgeState {
    /// Newest value and bounds of each run-time parameter, by key.
    cache: HashMap<String, ParamEvent>,
    expected: usize,
    pending_sets: Vec<PendingSet>,
    /// Operator requests waiting for the supervisor: id, responder, since.
    pending_ops: Vec<(u64, Responder, Instant)>,
    next_op_id: u64,
    remote_arm: bool,
    last_list: Option<Instant>,
}

impl BridgeState {
    /// Asks the owners for every parameter until all have answered (they may start after us),
    /// then every 5 s (values set by `rig param` arrive as events anyway).
    fn refresh_list(&mut self, params: &mut ParamClient) {
        let every = if self.cache.len() < self.expected {
            Duration::from_millis(500)
        } else {
            Duration::from_secs(5)
        };
        if self.last_list.is_none_or(|t| t.elapsed() >= every) {
            let _ = params.send(param_op::LIST, "", 0.0);
            self.last_list = Some(Instant::now());
        }
    }

    fn take_param_events(
        &mut self,
        params: &ParamClient,
        channel: &RawChannel,
        server: &foxglove::WebSocketServerHandle,
        buf: &mut Vec<u8>,
        offset: i64,
    ) {
        let mut changed = Vec::new();
        let mut answered = Vec::new();
        params.drain(|e| {
            if channel.has_sinks() {
                JsonWriter::write(e, buf);
                let log_time = Some((e.t_ns as i64 + offset).max(0) as u64);
                channel.log_with_meta(buf, PartialMetadata { log_time });
            }
            let key = e.key.as_str().to_string();
            match e.status {
                param_status::INFO | param_status::APPLIED => {
                    if e.status == param_status::APPLIED {
                        changed.push(param_of(e));
                    }
                    self.cache.insert(key, *e);
                }
                _ => {}
            }
            if e.status != param_status::PENDING {
                answered.push(*e);
            }
        });
        for e in answered {
            self.answer_set(&e);
        }
        if !changed.is_empty() {
            // Every client's Parameters panel follows changes, whoever made them.
            server.publish_parameter_values(changed);
        }
        self.finish_sets(false);
    }

    fn answer_set(&mut self, e: &ParamEvent) {
        for p in self.pending_sets.iter_mut() {
            if let Some(i) = p.ids.iter().position(|(id, _)| *id == e.request_id) {
                p.ids.swap_remove(i);
                if e.status == param_status::REFUSED {
                    p.client.send_error(format!(
                        "{}: refused: {}",
                        e.key.as_str(),
                        e.detail.as_str()
                    ));
                }
                // The value in force either way: the panel shows what the loop runs.
                p.done.push(param_of(e));
            }
        }
    }

    /// Answers the sets that are complete (or, with `expired`, too old).
    fn finish_sets(&mut self, expired: bool) {
        let mut i = 0;
        while i < self.pending_sets.len() {
            let p = &self.pending_sets[i];
            let late = p.since.elapsed() > ANSWER_TIMEOUT;
            if p.ids.is_empty() || (expired && late) {
                let p = self.pending_sets.swap_remove(i);
                for (_, key) in &p.ids {
                    p.client
                        .send_error(format!("{key}: no answer from the stack (is it running?)"));
                }
                p.responder.respond(p.done);
            } else {
                i += 1;
            }
        }
    }

    fn expire(&mut self) {
        self.finish_sets(true);
        let mut i = 0;
        while i < self.pending_ops.len() {
            if self.pending_ops[i].2.elapsed() > ANSWER_TIMEOUT {
                let (_, r, _) = self.pending_ops.swap_remove(i);
                r.respond_ok(answer_json(false, "no answer from rig-supervisor"));
            } else {
                i += 1;
            }
        }
    }

    fn take_safety(&mut self, safety: &Sub<SafetyEvent>) {
        let mut answers = Vec::new();
        safety.drain(|e| {
            if e.request_id != 0 {
                answers.push(*e);
            }
        });
        for e in answers {
            if let Some(i) = self
                .pending_ops
                .iter()
                .position(|(id, _, _)| *id == e.request_id)
            {
                let (_, r, _) = self.pending_ops.swap_remove(i);
                r.respond_ok(answer_json(e.refused == 0, &e.to_string()));
            }
        }
    }

    fn handle(
        &mut self,
        ask: Ask,
        params: &mut ParamClient,
        operators: &rig_bus::Pub<OperatorRequest>,
    ) {
        match ask {
            Ask::Operator { request, responder } => {
                if request == operator::ARM && !self.remote_arm {
                    responder.respond_ok(answer_json(
                        false,
                        "arming is local: run `rig arm` on the rig's machine (or set \
                         live.remote_arm = true in the rig file)",
                    ));
                    return;
                }
                self.next_op_id += 2;
                let id = self.next_op_id;
                let sent = operators.send(&OperatorRequest {
                    t_ns: now_ns(),
                    id,
                    request,
                    _pad: [0; 7],
                });
                match sent {
                    Ok(()) => self.pending_ops.push((id, responder, Instant::now())),
                    Err(e) => responder.respond_ok(answer_json(false, &e.to_string())),
                }
            }
            Ask::Get { names, responder } => {
                let mut out: Vec<Parameter> = if names.is_empty() {
                    self.cache.values().map(param_of).collect()
                } else {
                    names
                        .iter()
                        .filter_map(|n| self.cache.get(n).map(param_of))
                        .collect()
                };
                out.sort_by(|a, b| a.name.cmp(&b.name));
                responder.respond(out);
            }
            Ask::Set {
                client,
                params: wanted,
                responder,
            } => {
                let mut ids = Vec::new();
                let mut done = Vec::new();
                for p in &wanted {
                    let Some(value) = number(p) else {
                        client.send_error(format!(
                            "{}: expected a number (float64 or integer)",
                            p.name
                        ));
                        if let Some(e) = self.cache.get(&p.name) {
                            done.push(param_of(e));
                        }
                        continue;
                    };
                    if !self.cache.contains_key(&p.name) {
                        client.send_error(format!(
                            "{}: not a run-time parameter of this rig (see `rig param list`)",
                            p.name
                        ));
                        continue;
                    }
                    match params.send(param_op::SET, &p.name, value) {
                        Ok(id) => ids.push((id, p.name.clone())),
                        Err(e) => client.send_error(format!("{}: {e}", p.name)),
                    }
                }
                self.pending_sets.push(PendingSet {
                    client,
                    responder,
                    ids,
                    done,
                    since: Instant::now(),
                });
                self.finish_sets(false);
            }
        }
    }
}
