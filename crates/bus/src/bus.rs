//! Node setup, service opening with recovery, and typed endpoints.
//!
//! One [`Bus`] per process. Each topic is a publish-subscribe service plus an event service of
//! the same name: the publisher notifies after every send, so a subscriber sleeps in the kernel
//! (poll on the listener's fd) until data is there — no busy polling. A [`Bus::reader`] is a
//! subscriber without a listener, for whoever only looks when something else woke it (the
//! supervisor's states and heartbeats) or on its own timer (the logger, `rig top`): publishers
//! pay one notification (a datagram and a wake-up) per listener, so a reader costs the control
//! loop nothing. Services are opened with
//! the same settings everywhere (from [`Topic`]); `rig up` creates them all once and holds them
//! open so a process killed mid-creation cannot wedge them.

use crate::instance::Instance;
use crate::topic::Topic;
use core::time::Duration;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::event::EventOpenOrCreateError;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::{event, publish_subscribe};
use std::fmt;

/// Why the bus could not do what was asked. The message says what to run where that helps.
#[derive(Debug)]
pub struct BusError(pub String);

impl fmt::Display for BusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for BusError {}

fn err(msg: impl Into<String>) -> BusError {
    BusError(msg.into())
}

/// Event id sent after each published sample.
const EVENT_SAMPLE: usize = 1;
/// Event id iceoryx2 emits when it cleans up a dead notifier (a killed publisher).
const EVENT_NOTIFIER_DEAD: usize = 2;

/// How long service opening keeps retrying transient failures before giving up.
const OPEN_RETRY: Duration = Duration::from_secs(3);

/// A process's connection to its stack instance.
pub struct Bus {
    node: Node<ipc::Service>,
    instance: Instance,
    /// Whether this process may force-remove a wedged service (only the long-lived owner).
    owner: bool,
}

/// A pub-sub service and its event service, kept open.
pub struct ServiceHandle<T: Topic> {
    pub pubsub: publish_subscribe::PortFactory<ipc::Service, T, ()>,
    pub event: event::PortFactory<ipc::Service>,
}

impl Bus {
    /// Joins `instance` as process `name` (e.g. `rig-controller`). Cleans up nodes left by
    /// killed processes first, so their ports do not count against service limits.
    pub fn open(instance: &Instance, name: &str) -> Result<Bus, BusError> {
        crate::instance::quiet_iceoryx_logs();
        let config = instance.iceoryx_config()?;
        let node_name =
            NodeName::new(name).map_err(|e| err(format!("invalid node name {name:?}: {e:?}")))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            // Shutdown is ours (signal-hook flag), so iceoryx2 must not swallow SIGINT/SIGTERM.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| {
                err(format!(
                    "cannot create iceoryx2 node for {name} in instance {:?}: {e:?} \
                     (is /dev/shm writable? try `rig clean --instance {}`)",
                    instance.name(),
                    instance.name()
                ))
            })?;
        let bus = Bus {
            node,
            instance: instance.clone(),
            owner: false,
        };
        bus.cleanup_dead_nodes();
        Ok(bus)
    }

    /// Marks this bus as the long-lived owner of the services (`rig up`), allowing it to
    /// force-remove a service wedged by a process killed during its creation.
    pub fn set_owner(&mut self, owner: bool) {
        self.owner = owner;
    }

    pub fn instance(&self) -> &Instance {
        &self.instance
    }

    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// Removes the resources of dead nodes (processes killed with SIGKILL). Returns how many
    /// were cleaned.
    pub fn cleanup_dead_nodes(&self) -> u64 {
        self.node.try_cleanup_dead_nodes().cleanups
    }

    /// Names of the live nodes of this instance, with pids.
    pub fn live_nodes(&self) -> Vec<(String, u32)> {
        let mut out = Vec::new();
        let _ = Node::<ipc::Service>::list(self.node.config(), |state| {
            if let NodeState::Alive(view) = state {
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().to_string())
                    .unwrap_or_default();
                out.push((
                    name,
                    view.id()
                        .pid::<ipc::Service>()
                        .map(|p| p.value() as u32)
                        .unwrap_or(0),
                ));
            }
            CallbackProgression::Continue
        });
        out
    }

    /// Opens (or creates) the services of topic `T` under its standard name.
    pub fn service<T: Topic>(&self) -> Result<ServiceHandle<T>, BusError> {
        self.service_named::<T>(T::NAME)
    }

    /// Opens (or creates) the services of topic `T` under `name` (for `rig/latency/<p>`).
    pub fn service_named<T: Topic>(&self, name: &str) -> Result<ServiceHandle<T>, BusError> {
        let service_name = ServiceName::new(name)
            .map_err(|e| err(format!("invalid service name {name:?}: {e:?}")))?;
        let deadline = std::time::Instant::now() + OPEN_RETRY;
        let mut forced = false;
        loop {
            let result = self.try_open::<T>(&service_name);
            match result {
                Ok(handle) => return Ok(handle),
                Err((msg, retry)) => {
                    if !retry || std::time::Instant::now() >= deadline {
                        if self.owner && !forced {
                            // A process killed while creating this service left it half-made;
                            // nothing can use it, so removing it cannot hurt anyone.
                            eprintln!(
                                "rig: service {name} is wedged ({msg}); removing and recreating it"
                            );
                            self.force_remove(&service_name);
                            forced = true;
                            continue;
                        }
                        return Err(err(format!(
                            "cannot open service {name} in instance {:?}: {msg}. \
                             If a process was killed while creating it, run \
                             `rig clean --instance {}` (with the stack stopped) and retry",
                            self.instance.name(),
                            self.instance.name()
                        )));
                    }
                    self.cleanup_dead_nodes();
                    std::thread::sleep(Duration::from_millis(50));
                }
            }
        }
    }

    fn force_remove(&self, service_name: &ServiceName) {
        // SAFETY: only called by the owner for a service that cannot be opened at all, so no
        // process can be using it.
        unsafe {
            let _ = self
                .node
                .force_remove_service(service_name, MessagingPattern::PublishSubscribe);
            let _ = self
                .node
                .force_remove_service(service_name, MessagingPattern::Event);
        }
    }

    /// One attempt; on failure returns a description and whether retrying may help.
    fn try_open<T: Topic>(
        &self,
        service_name: &ServiceName,
    ) -> Result<ServiceHandle<T>, (String, bool)> {
        let pubsub = self
            .node
            .service_builder(service_name)
            .publish_subscribe::<T>()
            .enable_safe_overflow(true)
            .history_size(T::HISTORY)
            .subscriber_max_buffer_size(T::MAX_BUFFER.max(T::HISTORY).max(1))
            .subscriber_max_borrowed_samples(2)
            .max_publishers(T::MAX_PUBLISHERS)
            .max_subscribers(16)
            .max_nodes(32)
            .open_or_create()
            .map_err(|e| (format!("{e:?}"), pubsub_retryable(&e)))?;
        let event = self
            .node
            .service_builder(service_name)
            .event()
            .max_notifiers(32)
            .max_listeners(16)
            .max_nodes(40)
            .notifier_dead_event(EventId::new(EVENT_NOTIFIER_DEAD))
            .open_or_create()
            .map_err(|e| (format!("{e:?}"), event_retryable(&e)))?;
        Ok(ServiceHandle { pubsub, event })
    }

    /// A publisher on topic `T`.
    pub fn publisher<T: Topic>(&self) -> Result<Pub<T>, BusError> {
        self.publisher_named::<T>(T::NAME)
    }

    pub fn publisher_named<T: Topic>(&self, name: &str) -> Result<Pub<T>, BusError> {
        let handle = self.service_named::<T>(name)?;
        let deadline = std::time::Instant::now() + OPEN_RETRY;
        let publisher = loop {
            match handle.pubsub.publisher_builder().create() {
                Ok(p) => break p,
                Err(e) => {
                    // Usually ports of killed processes still counted: clean and retry.
                    if std::time::Instant::now() >= deadline {
                        return Err(err(format!(
                            "cannot create a publisher on {name}: {e:?}. Another live process \
                             may already publish there (see `rig status`), or run `rig clean`"
                        )));
                    }
                    self.cleanup_dead_nodes();
                    std::thread::sleep(Duration::from_millis(50));
                }
            }
        };
        let notifier = handle
            .event
            .notifier_builder()
            .default_event_id(EventId::new(EVENT_SAMPLE))
            .create()
            .map_err(|e| err(format!("cannot create a notifier on {name}: {e:?}")))?;
        Ok(Pub {
            publisher,
            notifier,
            _handle: handle,
        })
    }

    /// A subscriber on topic `T` keeping up to `buffer` unread samples (older ones are dropped
    /// when it falls behind: newest wins). Control-path subscribers use 1–4; the logger more.
    pub fn subscriber<T: Topic>(&self, buffer: usize) -> Result<Sub<T>, BusError> {
        self.subscriber_named::<T>(T::NAME, buffer)
    }

    /// A subscriber on topic `T` that is never woken (no listener, [`Sub::fd`] is -1): it
    /// finds what was published when its owner looks. Publishers do not notify it.
    pub fn reader<T: Topic>(&self, buffer: usize) -> Result<Sub<T>, BusError> {
        self.reader_named::<T>(T::NAME, buffer)
    }

    /// [`Bus::reader`] on the service `name`.
    pub fn reader_named<T: Topic>(&self, name: &str, buffer: usize) -> Result<Sub<T>, BusError> {
        self.sub_named(name, buffer, false)
    }

    pub fn subscriber_named<T: Topic>(
        &self,
        name: &str,
        buffer: usize,
    ) -> Result<Sub<T>, BusError> {
        self.sub_named(name, buffer, true)
    }

    fn sub_named<T: Topic>(
        &self,
        name: &str,
        buffer: usize,
        woken: bool,
    ) -> Result<Sub<T>, BusError> {
        let handle = self.service_named::<T>(name)?;
        let buffer = buffer.clamp(1, T::MAX_BUFFER.max(1));
        let subscriber = handle
            .pubsub
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| err(format!("cannot create a subscriber on {name}: {e:?}")))?;
        let listener = woken
            .then(|| {
                handle
                    .event
                    .listener_builder()
                    .create()
                    .map_err(|e| err(format!("cannot create a listener on {name}: {e:?}")))
            })
            .transpose()?;
        Ok(Sub {
            subscriber,
            listener,
            _handle: handle,
        })
    }
}

/// Whether opening a service failed for a passing reason (another process is creating or
/// tearing it down), the same for both kinds of service: iceoryx2 names these alike in the
/// publish-subscribe and the event open errors, `$O`.
macro_rules! open_retryable {
    ($o:expr, $O:ident) => {
        matches!(
            $o,
            $O::Interrupt
                | $O::ExceedsMaxNumberOfNodes
                | $O::IsMarkedForDestruction
                | $O::HangsInCreation
                | $O::ServiceInCorruptedState
                | $O::DoesNotExist
        )
    };
}

fn pubsub_retryable(e: &PublishSubscribeOpenOrCreateError) -> bool {
    use iceoryx2::service::builder::publish_subscribe::{
        PublishSubscribeCreateError as C, PublishSubscribeOpenError as O,
    };
    match e {
        PublishSubscribeOpenOrCreateError::PublishSubscribeOpenError(o) => open_retryable!(o, O),
        PublishSubscribeOpenOrCreateError::PublishSubscribeCreateError(c) => matches!(
            c,
            C::Interrupt
                | C::IsBeingCreatedByAnotherInstance
                | C::HangsInCreation
                | C::AlreadyExists
        ),
        PublishSubscribeOpenOrCreateError::SystemInFlux => true,
    }
}

fn event_retryable(e: &EventOpenOrCreateError) -> bool {
    use iceoryx2::service::builder::event::{EventCreateError as C, EventOpenError as O};
    match e {
        EventOpenOrCreateError::EventOpenError(o) => open_retryable!(o, O),
        EventOpenOrCreateError::EventCreateError(c) => {
            matches!(c, C::IsBeingCreatedByAnotherInstance | C::AlreadyExists)
        }
        EventOpenOrCreateError::SystemInFlux => true,
    }
}

/// Typed publisher: send never blocks (safe overflow), then wakes the subscribers.
pub struct Pub<T: Topic> {
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    _handle: ServiceHandle<T>,
}

impl<T: Topic> Pub<T> {
    /// Publishes a copy of `value` into shared memory and notifies listeners. No allocation but
    /// iceoryx2's one per loan (see [`crate::alloc`]).
    pub fn send(&self, value: &T) -> Result<(), BusError> {
        // iceoryx2 allocates once per loan: counted apart (crate::alloc).
        let sample = crate::alloc::in_bus_loan(|| self.publisher.loan_uninit())
            .map_err(|e| err(format!("{}: loan failed: {e:?}", T::NAME)))?;
        let sample = sample.write_payload(*value);
        sample
            .send()
            .map_err(|e| err(format!("{}: send failed: {e:?}", T::NAME)))?;
        // A listener of a dead process may make notify fail; the data is delivered anyway.
        let _ = self.notifier.notify();
        Ok(())
    }

    /// Connects subscribers that appeared since the last send, handing them the history
    /// (`Topic::HISTORY`): a quiet publisher calls this now and then, or a late subscriber
    /// would see the history only at the next send.
    pub fn update_connections(&self) {
        use iceoryx2::port::update_connections::UpdateConnections;
        let _ = self.publisher.update_connections();
    }

    /// Publishes a large message by writing it in place (no stack copy of the whole value).
    pub fn send_with(&self, fill: impl FnOnce(&mut T)) -> Result<(), BusError>
    where
        T: Default,
    {
        // iceoryx2 allocates once per loan: counted apart (crate::alloc).
        let sample = crate::alloc::in_bus_loan(|| self.publisher.loan_uninit())
            .map_err(|e| err(format!("{}: loan failed: {e:?}", T::NAME)))?;
        let mut sample = sample.write_payload(T::default());
        fill(sample.payload_mut());
        sample
            .send()
            .map_err(|e| err(format!("{}: send failed: {e:?}", T::NAME)))?;
        let _ = self.notifier.notify();
        Ok(())
    }
}

/// Typed subscriber with an fd to wait on (none for a [`Bus::reader`]).
pub struct Sub<T: Topic> {
    subscriber: Subscriber<ipc::Service, T, ()>,
    listener: Option<Listener<ipc::Service>>,
    _handle: ServiceHandle<T>,
}

impl<T: Topic> Sub<T> {
    /// A reader made a subscriber that is woken by its publishers: a listener on the service
    /// it already has open (quick: no service to open again; a standby rig-io taking over).
    pub fn woken(mut self) -> Result<Self, BusError> {
        if self.listener.is_none() {
            let listener = self
                ._handle
                .event
                .listener_builder()
                .create()
                .map_err(|e| err(format!("cannot create a listener on {}: {e:?}", T::NAME)))?;
            self.listener = Some(listener);
        }
        Ok(self)
    }

    /// The listener's file descriptor, readable when a publisher has notified; -1 for a
    /// reader (poll(2) skips a negative descriptor).
    pub fn fd(&self) -> i32 {
        // SAFETY: the fd lives as long as the listener, which `self` owns.
        self.listener
            .as_ref()
            .map_or(-1, |l| unsafe { l.file_descriptor().native_handle() })
    }

    /// Consumes pending notifications without blocking. Call it when this fd polled
    /// readable *and* whenever the wait timed out, then look at the queue
    /// ([`crate::poll::wait_listening`] does both).
    ///
    /// Why on a time-out too: iceoryx2 0.10's event (a datagram socket beside a shared
    /// "notified" flag) can lose a wake-up for good. A notifier sets the flag *after* sending
    /// its datagram; if this listener's drain, which follows its own reset of the flag, reads
    /// that datagram first, the flag is left set with nothing to read. From then on every
    /// notifier sees "already notified" and sends nothing, and the fd never polls readable
    /// again, until this is called. A loop that called it only when readable lost its
    /// wake-ups for the rest of the run: rig-io answered 4842 of 5696 frames with its
    /// watchdog's duty 0 while its supervisors answered every one in 0.2 ms. Called on a
    /// time-out as well, a lost wake-up costs at most the time to the loop's next timer (each
    /// call is two `recvfrom`s, so not on every wake-up of a loop with several fds).
    pub fn clear_events(&self) {
        if let Some(l) = &self.listener {
            let _ = l.try_wait(|_| {});
        }
    }

    /// Takes every unread sample and returns the newest (newest wins). Non-blocking.
    pub fn latest(&self) -> Option<T> {
        let mut newest = None;
        while let Ok(Some(sample)) = self.subscriber.receive() {
            newest = Some(*sample.payload());
        }
        newest
    }

    /// The newest sample and how many were unread (all of them are consumed). Non-blocking.
    pub fn latest_counted(&self) -> Option<(T, usize)> {
        let mut newest = None;
        let mut n = 0;
        while let Ok(Some(sample)) = self.subscriber.receive() {
            newest = Some(*sample.payload());
            n += 1;
        }
        newest.map(|v| (v, n))
    }

    /// Hands every unread sample, oldest first, to `f`. Non-blocking. Returns how many.
    pub fn drain(&self, mut f: impl FnMut(&T)) -> usize {
        let mut n = 0;
        while let Ok(Some(sample)) = self.subscriber.receive() {
            f(sample.payload());
            n += 1;
        }
        n
    }
}
