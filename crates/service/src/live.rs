//! Live view (`--live`): the recording's channels, schemas and messages streamed to Foxglove
//! over its WebSocket protocol (`foxglove.websocket.v1`, the `foxglove` crate's server; the crate
//! negotiates it under the subprotocol name `foxglove.sdk.v1`, the same messages).
//!
//! The recorder's writer hands every channel registration and every written message to a
//! [`RecordTap`] ([`LiveServer::tap`]). The tap copies the message into a bounded queue with
//! `try_send`: a full queue drops the message and counts it ([`LiveStats::dropped`]), so the
//! live view never holds up the writer (nor, inline, the control loop), and the recording
//! never loses a message for it. A forwarder thread takes the queue and logs each message
//! with its recorded log time to the server's channel of the same topic, schema and
//! encoding. The server keeps its own queue per client (`message_backlog`): a slow client
//! loses its oldest messages there (the crate logs it, throttled, but does not count them).
//!
//! The server runs on its own one-worker tokio runtime; its port is bound when
//! [`LiveServer::start`] returns (port 0 picks a free one, [`LiveServer::addr`] says which).

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use foxglove::{ChannelBuilder, Context, PartialMetadata, RawChannel, Schema, WebSocketServer};
use hitchbench_record::{RecordTap, TapChannel};
use serde::Serialize;

/// What a live server could not do.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// The runtime or the forwarder thread could not be started.
    #[error("live view: {what}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// OS error.
        source: std::io::Error,
    },
    /// The WebSocket server did not start (e.g. the address is taken).
    #[error("live view: starting the Foxglove WebSocket server on {addr}: {detail}")]
    Server {
        /// The address asked for.
        addr: SocketAddr,
        /// The server's error.
        detail: String,
    },
}

/// Live server tuning.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveOptions {
    /// Where to listen (default 127.0.0.1:8765, Foxglove's default connection).
    pub addr: SocketAddr,
    /// Messages the tap's queue holds before it drops (and counts) new ones. Default 65 536,
    /// the recorder's own queue: a lockstep run hands the tap its messages as fast as the
    /// recorder writes them, faster than the forwarder passes them to the server for a while;
    /// at most ~45 MB of plant states.
    pub queue_capacity: usize,
    /// Messages the server queues per client before it drops that client's oldest ones.
    pub message_backlog: usize,
}

/// Foxglove's default WebSocket address.
pub const DEFAULT_LIVE_ADDR: &str = "127.0.0.1:8765";

impl Default for LiveOptions {
    fn default() -> Self {
        LiveOptions {
            addr: SocketAddr::from(([127, 0, 0, 1], 8765)),
            queue_capacity: 65_536,
            message_backlog: 1024,
        }
    }
}

/// What the live view passed on and dropped (in the run's report).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LiveStats {
    /// Channels advertised.
    pub channels: u64,
    /// Messages handed to the server.
    pub forwarded: u64,
    /// Messages dropped because the tap's queue was full (never dropped from the recording).
    pub dropped: u64,
    /// Clients connected when the stats were taken.
    pub clients: u64,
}

#[derive(Default)]
struct Counters {
    channels: AtomicU64,
    forwarded: AtomicU64,
    dropped: AtomicU64,
}

enum Item {
    Channel {
        id: u16,
        topic: String,
        schema: Schema,
        message_encoding: String,
    },
    Message {
        channel: u16,
        log_time_ns: u64,
        payload: Vec<u8>,
    },
}

/// A running Foxglove WebSocket server fed by recorder taps. Dropping it stops the server.
pub struct LiveServer {
    context: Arc<Context>,
    server: Mutex<Option<foxglove::WebSocketServerHandle>>,
    runtime: Option<tokio::runtime::Runtime>,
    addr: SocketAddr,
    queue_capacity: usize,
    counters: Arc<Counters>,
    forwarders: Mutex<Vec<JoinHandle<()>>>,
}

impl std::fmt::Debug for LiveServer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveServer")
            .field("addr", &self.addr)
            .finish_non_exhaustive()
    }
}

impl LiveServer {
    /// Starts the server on `options.addr` (bound when this returns).
    pub fn start(options: &LiveOptions) -> Result<LiveServer, LiveError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("hitchbench-live")
            .enable_all()
            .build()
            .map_err(|source| LiveError::Io {
                what: "starting the server runtime",
                source,
            })?;
        let context = Context::new();
        let server = runtime
            .block_on(
                WebSocketServer::new()
                    .name("hitchbench")
                    .bind(options.addr.ip().to_string(), options.addr.port())
                    .message_backlog_size(options.message_backlog.max(1))
                    .context(&context)
                    .tokio_runtime(runtime.handle())
                    .start(),
            )
            .map_err(|e| LiveError::Server {
                addr: options.addr,
                detail: e.to_string(),
            })?;
        let addr = SocketAddr::new(options.addr.ip(), server.port());
        Ok(LiveServer {
            context,
            server: Mutex::new(Some(server)),
            runtime: Some(runtime),
            addr,
            queue_capacity: options.queue_capacity.max(1),
            counters: Arc::new(Counters::default()),
            forwarders: Mutex::new(Vec::new()),
        })
    }

    /// The address the server listens on.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// A tap for one recording, with its forwarder thread (which ends once the tap is dropped,
    /// i.e. when the recording is finished).
    pub fn tap(&self) -> Result<Box<dyn RecordTap>, LiveError> {
        let (tx, rx) = sync_channel(self.queue_capacity);
        let context = Arc::clone(&self.context);
        let counters = Arc::clone(&self.counters);
        let thread = std::thread::Builder::new()
            .name("hitchbench-live-fwd".into())
            .spawn(move || forward(&rx, &context, &counters))
            .map_err(|source| LiveError::Io {
                what: "starting the forwarder thread",
                source,
            })?;
        self.forwarders
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .push(thread);
        Ok(Box::new(LiveTap {
            tx,
            counters: Arc::clone(&self.counters),
        }))
    }

    /// Waits for the forwarders of finished recordings (their taps dropped) to pass on what
    /// their queues hold, then returns the counts.
    pub fn drain(&self) -> LiveStats {
        let threads = std::mem::take(
            &mut *self
                .forwarders
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner()),
        );
        for t in threads {
            if t.join().is_err() {
                tracing::error!("live view: the forwarder thread panicked");
            }
        }
        self.stats()
    }

    /// The counts so far.
    pub fn stats(&self) -> LiveStats {
        let clients = self
            .server
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .as_ref()
            .map_or(0, |s| s.client_count() as u64);
        LiveStats {
            channels: self.counters.channels.load(Ordering::Relaxed),
            forwarded: self.counters.forwarded.load(Ordering::Relaxed),
            dropped: self.counters.dropped.load(Ordering::Relaxed),
            clients,
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        let server = self
            .server
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .take();
        if let Some(server) = server {
            // Dropping the shutdown handle aborts the client tasks: the run is over.
            drop(server.stop());
        }
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_background();
        }
    }
}

/// The writer's side: copies and queues, never blocks on a message.
struct LiveTap {
    tx: SyncSender<Item>,
    counters: Arc<Counters>,
}

impl RecordTap for LiveTap {
    fn channel(&mut self, c: &TapChannel<'_>) {
        // Registrations are few and must precede their messages: wait for room.
        let item = Item::Channel {
            id: c.id,
            topic: c.topic.to_string(),
            schema: Schema::new(c.schema_name, c.schema_encoding, c.schema.to_vec()),
            message_encoding: c.message_encoding.to_string(),
        };
        if self.tx.send(item).is_err() {
            tracing::warn!(
                "live view: forwarder gone; channel {} not advertised",
                c.topic
            );
        }
    }

    fn message(&mut self, channel: u16, log_time_ns: u64, payload: &[u8]) {
        let item = Item::Message {
            channel,
            log_time_ns,
            payload: payload.to_vec(),
        };
        match self.tx.try_send(item) {
            Ok(()) => {}
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.counters.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

fn forward(rx: &Receiver<Item>, context: &Arc<Context>, counters: &Counters) {
    let mut channels: BTreeMap<u16, Arc<RawChannel>> = BTreeMap::new();
    while let Ok(item) = rx.recv() {
        match item {
            Item::Channel {
                id,
                topic,
                schema,
                message_encoding,
            } => {
                match ChannelBuilder::new(&topic)
                    .schema(schema)
                    .message_encoding(message_encoding)
                    .context(context)
                    .build_raw()
                {
                    Ok(ch) => {
                        channels.insert(id, ch);
                        counters.channels.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(e) => tracing::warn!("live view: channel {topic}: {e}"),
                }
            }
            Item::Message {
                channel,
                log_time_ns,
                payload,
            } => {
                if let Some(ch) = channels.get(&channel) {
                    ch.log_with_meta(
                        &payload,
                        PartialMetadata {
                            log_time: Some(log_time_ns),
                        },
                    );
                    counters.forwarded.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
    }
    for ch in channels.values() {
        ch.close();
    }
}
