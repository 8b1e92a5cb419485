//! The Zenoh transport (feature `bus`): session configuration, the solver-side
//! [`ZenohExchange`] with its handshake, the circulation's serve loop, and the tap publisher
//! used by `cusp replay --republish`. Key expressions and semantics: docs/protocol.md.
//!
//! Every session is configured before `open`: peer mode, multicast scouting and gossip off,
//! explicit endpoints (loopback by default). Liveliness tokens tell each side when the other
//! goes away, so a killed peer is an error (or a clean exit) within a fraction of a second
//! instead of a hang.

use super::remote::{Exchange, Remote};
use super::serve::{Control, Server};
use crate::error::{Error, Result};
use lpn::protocol::{self, keys, ProtocolError, Reply, Request, PROTOCOL_VERSION};
use lpn::Circulation;
use std::time::{Duration, Instant};
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::{ConsolidationMode, Querier};
use zenoh::sample::{Sample, SampleKind};
use zenoh::Wait;

/// Default endpoint: the circulation listens here and the solver connects here.
pub const DEFAULT_ENDPOINT: &str = "tcp/127.0.0.1:7447";

/// Where a session listens and connects, and under which prefix it talks.
#[derive(Debug, Clone, PartialEq)]
pub struct BusOptions {
    pub prefix: String,
    pub listen: Vec<String>,
    pub connect: Vec<String>,
}

impl BusOptions {
    /// The circulation side's defaults: listen on [`DEFAULT_ENDPOINT`].
    pub fn server(prefix: &str, listen: Vec<String>, connect: Vec<String>) -> BusOptions {
        let listen = if listen.is_empty() && connect.is_empty() { vec![DEFAULT_ENDPOINT.to_string()] } else { listen };
        BusOptions { prefix: prefix.into(), listen, connect }
    }

    /// The solver side's defaults: connect to [`DEFAULT_ENDPOINT`], listen on an ephemeral
    /// loopback port (never on all interfaces).
    pub fn client(prefix: &str, listen: Vec<String>, connect: Vec<String>) -> BusOptions {
        let connect = if listen.is_empty() && connect.is_empty() { vec![DEFAULT_ENDPOINT.to_string()] } else { connect };
        let listen = if listen.is_empty() { vec!["tcp/127.0.0.1:0".to_string()] } else { listen };
        BusOptions { prefix: prefix.into(), listen, connect }
    }

    fn describe(&self) -> String {
        format!("prefix `{}`, listen {:?}, connect {:?}", self.prefix, self.listen, self.connect)
    }
}

fn transport(e: impl std::fmt::Display) -> ProtocolError {
    ProtocolError::Transport(e.to_string())
}

/// The session configuration of docs/protocol.md §2.
pub fn config(opts: &BusOptions) -> std::result::Result<zenoh::Config, ProtocolError> {
    let mut c = zenoh::Config::default();
    let list = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let set = |c: &mut zenoh::Config, k: &str, v: &str| c.insert_json5(k, v).map_err(|e| transport(format!("zenoh config {k} = {v}: {e}")));
    set(&mut c, "mode", "\"peer\"")?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    set(&mut c, "listen/endpoints", &list(&opts.listen))?;
    set(&mut c, "connect/endpoints", &list(&opts.connect))?;
    // Retry a connect quickly so either side may start first without a multi-second wait.
    set(&mut c, "connect/retry", "{period_init_ms: 50, period_max_ms: 500, period_increase_factor: 2}")?;
    Ok(c)
}

fn open(opts: &BusOptions) -> std::result::Result<zenoh::Session, ProtocolError> {
    zenoh::open(config(opts)?).wait().map_err(|e| transport(format!("opening a zenoh session ({}): {e}", opts.describe())))
}

/// The solver side's transport: one Zenoh query per request.
pub struct ZenohExchange {
    session: zenoh::Session,
    querier: Querier<'static>,
    _token: LivelinessToken,
    circulation_alive: Subscriber<FifoChannelHandler<Sample>>,
    circulation_seen: bool,
    /// Longest wait for one reply.
    pub timeout: Duration,
    opts: BusOptions,
    last_step: u64,
}

impl ZenohExchange {
    fn check_alive(&mut self) -> std::result::Result<(), ProtocolError> {
        while let Ok(Some(s)) = self.circulation_alive.try_recv() {
            match s.kind() {
                SampleKind::Put => self.circulation_seen = true,
                SampleKind::Delete => return Err(ProtocolError::PeerGone { who: "circulation".into(), step: self.last_step }),
            }
        }
        Ok(())
    }

    /// One query with a given timeout; `Ok(None)` when nobody answered in time.
    fn query(&mut self, request: &[u8], timeout: Duration) -> std::result::Result<Option<Vec<u8>>, ProtocolError> {
        self.check_alive()?;
        let replies = self
            .querier
            .get()
            .payload(request.to_vec())
            .encoding(Encoding::APPLICATION_JSON)
            .wait()
            .map_err(|e| transport(format!("sending a query: {e}")))?;
        let deadline = Instant::now() + timeout;
        loop {
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let slice = (deadline - now).min(Duration::from_millis(50));
            match replies.recv_timeout(slice) {
                Ok(Some(reply)) => {
                    return match reply.into_result() {
                        Ok(sample) => Ok(Some(sample.payload().to_bytes().into_owned())),
                        Err(err) => {
                            let text = err.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_else(|_| "<binary>".into());
                            // A JSON error body is passed on as a reply so its code survives.
                            if protocol::decode_reply(text.as_bytes()).is_ok() {
                                Ok(Some(text.into_bytes()))
                            } else {
                                Err(ProtocolError::Remote { request: "query".into(), code: protocol::ErrorCode::ModelFailed, message: text })
                            }
                        }
                    };
                }
                Ok(None) => self.check_alive()?,
                // The query finished without a reply: no circulation is serving.
                Err(_) => {
                    self.check_alive()?;
                    if self.circulation_seen {
                        return Err(ProtocolError::PeerGone { who: "circulation".into(), step: self.last_step });
                    }
                    return Ok(None);
                }
            }
        }
    }

    /// The zenoh session (e.g. to declare more entities).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }
}

impl Exchange for ZenohExchange {
    fn call(&mut self, request: &[u8], kind: &str, step: u64) -> std::result::Result<Vec<u8>, ProtocolError> {
        match self.query(request, self.timeout)? {
            Some(bytes) => {
                if kind == "step" {
                    self.last_step = step;
                }
                Ok(bytes)
            }
            None => Err(ProtocolError::Timeout {
                request: kind.into(),
                step,
                waited_ms: self.timeout.as_millis() as u64,
                hint: format!("is the circulation still running? ({})", self.opts.describe()),
            }),
        }
    }

    fn describe(&self) -> String {
        format!("zenoh {}", self.opts.describe())
    }
}

/// Open a session, wait for a circulation to answer `hello` (either side may start first),
/// and return it as a [`Circulation`].
pub fn connect(opts: &BusOptions, client: &str, connect_timeout: Duration, query_timeout: Duration) -> std::result::Result<Remote<ZenohExchange>, ProtocolError> {
    connect_watching(opts, client, connect_timeout, query_timeout, &mut || Ok(()))
}

/// [`connect`], asking `watch` between `hello` tries whether the circulation can still answer:
/// a process this side started (`cusp run`) that has already exited is reported at once, with
/// what `watch` says about it, instead of after the whole connect timeout.
pub fn connect_watching(
    opts: &BusOptions,
    client: &str,
    connect_timeout: Duration,
    query_timeout: Duration,
    watch: &mut dyn FnMut() -> std::result::Result<(), ProtocolError>,
) -> std::result::Result<Remote<ZenohExchange>, ProtocolError> {
    let session = open(opts)?;
    let token = session.liveliness().declare_token(keys::alive_solver(&opts.prefix)).wait().map_err(transport)?;
    let alive = session.liveliness().declare_subscriber(keys::alive_circulation(&opts.prefix)).history(true).wait().map_err(transport)?;
    let querier = session
        .declare_querier(keys::rpc(&opts.prefix))
        .consolidation(ConsolidationMode::None)
        .timeout(query_timeout.max(Duration::from_millis(250)))
        .wait()
        .map_err(transport)?;
    let mut ex = ZenohExchange { session, querier, _token: token, circulation_alive: alive, circulation_seen: false, timeout: query_timeout, opts: opts.clone(), last_step: 0 };
    let hello = protocol::encode(&Request::Hello { protocol: PROTOCOL_VERSION.into(), client: client.into() });
    let deadline = Instant::now() + connect_timeout;
    loop {
        watch()?;
        if let Some(bytes) = ex.query(&hello, Duration::from_millis(250))? {
            let reply = protocol::decode_reply(&bytes)?;
            return Remote::from_announce(ex, reply);
        }
        if Instant::now() >= deadline {
            return Err(ProtocolError::Timeout {
                request: "hello".into(),
                step: 0,
                waited_ms: connect_timeout.as_millis() as u64,
                hint: format!("no circulation answered on `{}` ({}); is `cusp lpn serve` running with the same --prefix and endpoints?", keys::rpc(&opts.prefix), opts.describe()),
            });
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// How the serve loop ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ServeEnd {
    /// The solver sent `shutdown`.
    Shutdown { steps: u64 },
    /// The solver's liveliness token disappeared.
    SolverGone { steps: u64 },
    /// No request arrived within the idle timeout.
    Idle { steps: u64 },
    /// The process named by [`ServeOptions::parent`] ended.
    ParentGone { steps: u64 },
}

/// Options of the serve loop.
#[derive(Debug, Clone, Default)]
pub struct ServeOptions {
    /// Give up when no request arrives for this long (None: wait forever).
    pub idle_timeout: Option<Duration>,
    /// Exit when this process (pid) no longer exists: how `cusp run` ties the circulation it
    /// starts to itself without a timeout, which a slow or starved 3D side could outlast.
    pub parent: Option<u32>,
    /// Print one line per lifecycle event on stderr.
    pub verbose: bool,
}

/// Serve `circ` until the solver says `shutdown` or goes away.
pub fn serve(circ: Box<dyn Circulation>, opts: &BusOptions, sopts: &ServeOptions) -> Result<ServeEnd> {
    let session = open(opts)?;
    let mut server = Server::new(circ);
    let queryable = session.declare_queryable(keys::rpc(&opts.prefix)).wait().map_err(transport)?;
    let _token = session.liveliness().declare_token(keys::alive_circulation(&opts.prefix)).wait().map_err(transport)?;
    let solver = session.liveliness().declare_subscriber(keys::alive_solver(&opts.prefix)).history(true).wait().map_err(transport)?;
    let announce = protocol::encode(&server.announce());
    session.put(keys::announce(&opts.prefix), announce).encoding(Encoding::APPLICATION_JSON).wait().map_err(transport)?;
    if sopts.verbose {
        eprintln!("cusp lpn serve: serving `{}` ({} ports) on {}", server.circulation().name(), server.circulation().ports().len(), opts.describe());
    }
    let steps = |s: &Server| s.position().map_or(0, |p| p.0);
    let mut last_request = Instant::now();
    let end = loop {
        while let Ok(Some(s)) = solver.try_recv() {
            if s.kind() == SampleKind::Delete {
                if sopts.verbose {
                    eprintln!("cusp lpn serve: the solver side went away after step {}; exiting", steps(&server));
                }
                return Ok(ServeEnd::SolverGone { steps: steps(&server) });
            }
        }
        match queryable.recv_timeout(Duration::from_millis(50)) {
            Ok(Some(query)) => {
                last_request = Instant::now();
                let payload = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
                let (reply, control) = server.handle_bytes(&payload);
                if sopts.verbose {
                    if let Reply::Error(e) = &reply {
                        eprintln!("cusp lpn serve: refused a request: {}", e.message);
                    }
                }
                query
                    .reply(query.key_expr().clone(), protocol::encode(&reply))
                    .encoding(Encoding::APPLICATION_JSON)
                    .wait()
                    .map_err(|e| transport(format!("replying: {e}")))?;
                if control == Control::Shutdown {
                    break ServeEnd::Shutdown { steps: steps(&server) };
                }
            }
            Ok(None) => {
                if let Some(pid) = sopts.parent.filter(|&p| !process_alive(p)) {
                    if sopts.verbose {
                        eprintln!("cusp lpn serve: the parent process {pid} ended; exiting");
                    }
                    break ServeEnd::ParentGone { steps: steps(&server) };
                }
                if let Some(idle) = sopts.idle_timeout {
                    if last_request.elapsed() > idle {
                        break ServeEnd::Idle { steps: steps(&server) };
                    }
                }
            }
            Err(e) => return Err(Error::Coupling(format!("the queryable closed: {e}"))),
        }
    };
    // Let the final reply leave before the session closes.
    drop(queryable);
    let _ = session.close().wait();
    Ok(end)
}

/// Whether process `pid` exists (signal 0: no signal is sent, only the permission and
/// existence checks; EPERM means it exists under another user).
pub fn process_alive(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else { return false };
    if pid <= 0 {
        return false;
    }
    // SAFETY: kill with signal 0 performs no action on the target; it only reports.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Publishes copies of requests and replies on `<prefix>/tap/*` (for `cusp replay --republish`).
pub struct Tap {
    session: zenoh::Session,
    prefix: String,
}

impl Tap {
    pub fn open(opts: &BusOptions) -> std::result::Result<Tap, ProtocolError> {
        Ok(Tap { session: open(opts)?, prefix: opts.prefix.clone() })
    }

    pub fn publish(&self, request: &Request, reply: &Reply) -> std::result::Result<(), ProtocolError> {
        self.session.put(keys::tap_request(&self.prefix), protocol::encode(request)).encoding(Encoding::APPLICATION_JSON).wait().map_err(transport)?;
        self.session.put(keys::tap_reply(&self.prefix), protocol::encode(reply)).encoding(Encoding::APPLICATION_JSON).wait().map_err(transport)?;
        Ok(())
    }
}

/// A circulation process started by this one (`cusp run` starts `cusp lpn serve`): its stderr
/// is passed through line by line and its last lines kept, so that a child that exits — a
/// model that does not load, a crash mid-run — is reported with its exit status and its own
/// words instead of as a silent peer that never answers.
pub struct ServedChild {
    child: std::process::Child,
    /// How the child is named in messages, e.g. "`cusp lpn serve bad.toml` (pid 4711)".
    what: String,
    tail: std::sync::Arc<std::sync::Mutex<std::collections::VecDeque<String>>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

/// Lines of the child's stderr kept for an error message.
const TAIL_LINES: usize = 12;

impl ServedChild {
    /// Start `cmd` with its stderr captured; `what` names it in messages (the pid is added).
    pub fn spawn(mut cmd: std::process::Command, what: &str) -> Result<ServedChild> {
        let mut child = cmd.stderr(std::process::Stdio::piped()).spawn().map_err(|e| Error::Coupling(format!("starting {what}: {e}")))?;
        let what = format!("{what} (pid {})", child.id());
        let tail = std::sync::Arc::new(std::sync::Mutex::new(std::collections::VecDeque::new()));
        let reader = child.stderr.take().map(|err| {
            let tail = tail.clone();
            std::thread::spawn(move || {
                use std::io::BufRead;
                for line in std::io::BufReader::new(err).lines() {
                    let Ok(line) = line else { break };
                    eprintln!("{line}");
                    if let Ok(mut t) = tail.lock() {
                        if t.len() == TAIL_LINES {
                            t.pop_front();
                        }
                        t.push_back(line);
                    }
                }
            })
        });
        Ok(ServedChild { child, what, tail, reader })
    }

    pub fn id(&self) -> u32 {
        self.child.id()
    }

    /// `Some((exit status, last stderr lines))` once the child has exited, `None` while it runs.
    /// The lines are complete: the pipe is read to its end first (bounded by one second, in
    /// case something else holds the pipe open).
    pub fn exited(&mut self) -> Option<(std::process::ExitStatus, String)> {
        let status = self.child.try_wait().ok().flatten()?;
        if let Some(r) = self.reader.take() {
            let deadline = Instant::now() + Duration::from_secs(1);
            while !r.is_finished() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(5));
            }
            if r.is_finished() {
                let _ = r.join();
            }
        }
        let lines: Vec<String> = self.tail.lock().map(|t| t.iter().cloned().collect()).unwrap_or_default();
        let words = if lines.is_empty() { "it printed nothing on stderr".to_string() } else { lines.join("\n  ") };
        Some((status, words))
    }

    /// For [`connect_watching`]: an error once the child has exited.
    pub fn check(&mut self) -> std::result::Result<(), ProtocolError> {
        match self.exited() {
            None => Ok(()),
            Some((status, words)) => Err(ProtocolError::PeerExited { what: format!("{} exited ({status})", self.what), detail: format!("\n  {words}") }),
        }
    }

    /// `error` with the child's exit status and last words added when the child has exited
    /// (a circulation that crashed mid-run explains the error its absence caused).
    pub fn explain(&mut self, error: Error) -> Error {
        // An error that already reports this child's exit (from `check`) says it once.
        if matches!(error.root(), Error::Protocol(ProtocolError::PeerExited { what, .. }) if what.contains(&self.what)) {
            return error;
        }
        match self.exited() {
            Some((status, words)) if !status.success() => error.noted(format!("\n  the circulation process {} exited ({status}); its stderr ends:\n  {words}", self.what)),
            _ => error,
        }
    }

    /// Wait up to `grace` for the child to exit by itself (it does after `shutdown`), then kill it.
    pub fn finish(mut self, grace: Duration) {
        let deadline = Instant::now() + grace;
        loop {
            match self.child.try_wait() {
                Ok(Some(_)) => break,
                Ok(None) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(50)),
                _ => {
                    let _ = self.child.kill();
                    let _ = self.child.wait();
                    break;
                }
            }
        }
        if let Some(r) = self.reader.take() {
            if r.is_finished() {
                let _ = r.join();
            }
        }
    }
}
