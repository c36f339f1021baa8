//! The connections of both listeners: accepting with back-off, one cap shared by HTTP and
//! gRPC (kept under the process's file-descriptor limit), eviction of idle connections when
//! the cap is reached, and a forced close of whatever is left when the drain ends.
//!
//! A flood of idle connections therefore cannot lock anyone out: at the cap, a new
//! connection evicts the oldest connection with no request in progress, so `/health/live`
//! stays reachable; and `accept` never runs into the fd limit and spins or logs on it
//! every second.

use std::collections::BTreeMap;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::time::Sleep;
use tokio_util::sync::{CancellationToken, WaitForCancellationFutureOwned};

/// File descriptors kept free for everything that is not a connection (listeners, the
/// runtime, ONNX Runtime, model files, logs).
pub const RESERVED_FDS: u64 = 64;

/// The connection cap actually applied: `wanted`, but at most the file-descriptor limit
/// less [`RESERVED_FDS`] (the soft limit is first raised to the hard one).
pub fn effective_cap(wanted: usize) -> usize {
    let limit = rlimit::increase_nofile_limit(u64::MAX).ok().filter(|n| *n > 0);
    match limit {
        Some(n) => {
            let room = usize::try_from(n.saturating_sub(RESERVED_FDS).max(8)).unwrap_or(usize::MAX);
            wanted.min(room).max(1)
        }
        None => wanted.max(1),
    }
}

struct Entry {
    busy: Arc<AtomicUsize>,
    evictable: bool,
    close: CancellationToken,
}

struct Table {
    cap: usize,
    next_id: AtomicU64,
    open: Mutex<BTreeMap<u64, Entry>>,
    close_all: CancellationToken,
}

/// The open connections of both listeners (cheap to clone).
#[derive(Clone)]
pub struct Connections(Arc<Table>);

impl Connections {
    /// At most `cap` connections at once.
    pub fn new(cap: usize) -> Self {
        Self(Arc::new(Table {
            cap: cap.max(1),
            next_id: AtomicU64::new(0),
            open: Mutex::new(BTreeMap::new()),
            close_all: CancellationToken::new(),
        }))
    }

    /// The cap.
    pub fn cap(&self) -> usize {
        self.0.cap
    }

    /// Connections open now.
    pub fn len(&self) -> usize {
        self.lock().len()
    }

    /// Whether none is open.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<u64, Entry>> {
        self.0.open.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A slot for a new connection. At the cap, the oldest evictable connection with no
    /// request in progress is closed to make room; when none is idle the new connection is
    /// refused (`None`: close it).
    pub fn open(&self, evictable: bool) -> Option<Slot> {
        let mut open = self.lock();
        if open.len() >= self.0.cap {
            let victim = open.iter().find(|(_, e)| e.evictable && e.busy.load(Ordering::Acquire) == 0);
            let id = *victim?.0;
            if let Some(e) = open.remove(&id) {
                e.close.cancel();
            }
        }
        let id = self.0.next_id.fetch_add(1, Ordering::Relaxed);
        let busy = Arc::new(AtomicUsize::new(0));
        let close = self.0.close_all.child_token();
        open.insert(id, Entry { busy: busy.clone(), evictable, close: close.clone() });
        Some(Slot { id, table: self.clone(), busy, close })
    }

    /// Closes every connection now (the end of the drain).
    pub fn close_all(&self) {
        self.0.close_all.cancel();
    }
}

/// One connection's place in [`Connections`]; freed on drop.
pub struct Slot {
    id: u64,
    table: Connections,
    busy: Arc<AtomicUsize>,
    close: CancellationToken,
}

impl Slot {
    /// A handle that marks requests in progress on this connection (a busy connection is
    /// never evicted), for the connection's service.
    pub fn busy_counter(&self) -> BusyCounter {
        BusyCounter(self.busy.clone())
    }
}

impl Drop for Slot {
    fn drop(&mut self) {
        self.table.lock().remove(&self.id);
    }
}

/// Makes [`Busy`] guards for one connection.
#[derive(Clone)]
pub struct BusyCounter(Arc<AtomicUsize>);

impl BusyCounter {
    /// A request starts.
    pub fn enter(&self) -> Busy {
        self.0.fetch_add(1, Ordering::AcqRel);
        Busy(self.0.clone())
    }
}

/// A request in progress on a connection.
pub struct Busy(Arc<AtomicUsize>);

impl Drop for Busy {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

/// A connection's I/O, closed (reads and writes fail) when its slot is evicted or every
/// connection is closed, and optionally when no byte arrives within a first-byte deadline.
pub struct Guarded<IO> {
    io: IO,
    slot: Slot,
    closed: Pin<Box<WaitForCancellationFutureOwned>>,
    first_byte: Option<Pin<Box<Sleep>>>,
}

impl<IO> Guarded<IO> {
    /// Guards `io` with `slot`; with `first_byte`, a connection that sends nothing for that
    /// long is closed (for listeners whose protocol stack has no handshake timeout).
    pub fn new(io: IO, slot: Slot, first_byte: Option<Duration>) -> Self {
        let closed = Box::pin(slot.close.clone().cancelled_owned());
        let first_byte = first_byte.map(|d| Box::pin(tokio::time::sleep(d)));
        Self { io, slot, closed, first_byte }
    }

    /// The connection's slot.
    pub fn slot(&self) -> &Slot {
        &self.slot
    }

    fn check_closed(&mut self, cx: &mut Context<'_>) -> io::Result<()> {
        if self.closed.as_mut().poll(cx).is_ready() {
            return Err(io::Error::new(io::ErrorKind::ConnectionAborted, "connection closed by the server"));
        }
        Ok(())
    }
}

impl<IO: AsyncRead + Unpin> AsyncRead for Guarded<IO> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = &mut *self;
        this.check_closed(cx)?;
        let before = buf.filled().len();
        let poll = Pin::new(&mut this.io).poll_read(cx, buf);
        if let Some(deadline) = this.first_byte.as_mut() {
            match poll {
                Poll::Ready(Ok(())) if buf.filled().len() > before => this.first_byte = None,
                Poll::Pending if deadline.as_mut().poll(cx).is_ready() => {
                    return Poll::Ready(Err(io::Error::new(io::ErrorKind::TimedOut, "client sent nothing")));
                }
                _ => {}
            }
        }
        poll
    }
}

impl<IO: AsyncWrite + Unpin> AsyncWrite for Guarded<IO> {
    fn poll_write(mut self: Pin<&mut Self>, cx: &mut Context<'_>, data: &[u8]) -> Poll<io::Result<usize>> {
        self.check_closed(cx)?;
        Pin::new(&mut self.io).poll_write(cx, data)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        self.check_closed(cx)?;
        Pin::new(&mut self.io).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        self.check_closed(cx)?;
        Pin::new(&mut self.io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }
}

/// tonic puts this into every request's extensions: the gRPC guard layer marks the
/// connection busy with it while a call is open.
impl tonic::transport::server::Connected for Guarded<TcpStream> {
    type ConnectInfo = BusyCounter;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.slot.busy_counter()
    }
}

/// Errors of one connection that came and went before `accept` returned it: retry at once.
fn is_transient(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::ConnectionAborted | io::ErrorKind::ConnectionReset | io::ErrorKind::Interrupted
    )
}

/// `accept` that backs off (10 ms doubling to 1 s) when the process is out of file
/// descriptors or memory, instead of spinning, and logs that at most once every 10 s.
pub struct Acceptor {
    listener: TcpListener,
    name: &'static str,
    backoff: Duration,
    last_log: Option<Instant>,
    failures_since_log: u64,
}

impl Acceptor {
    /// Accepts on `listener` (`name` for the logs).
    pub fn new(listener: TcpListener, name: &'static str) -> Self {
        Self { listener, name, backoff: Duration::ZERO, last_log: None, failures_since_log: 0 }
    }

    /// The next connection, with `TCP_NODELAY` set (small replies must not wait).
    pub async fn accept(&mut self) -> TcpStream {
        const FIRST: Duration = Duration::from_millis(10);
        const MOST: Duration = Duration::from_secs(1);
        const LOG_EVERY: Duration = Duration::from_secs(10);
        loop {
            match self.listener.accept().await {
                Ok((stream, _)) => {
                    self.backoff = Duration::ZERO;
                    let _ = stream.set_nodelay(true);
                    return stream;
                }
                Err(e) if is_transient(&e) => {}
                Err(e) => {
                    self.failures_since_log += 1;
                    if self.last_log.is_none_or(|t| t.elapsed() >= LOG_EVERY) {
                        tracing::warn!(
                            listener = self.name,
                            error = %e,
                            failures = self.failures_since_log,
                            "accept failed; backing off"
                        );
                        self.last_log = Some(Instant::now());
                        self.failures_since_log = 0;
                    }
                    self.backoff = (self.backoff * 2).clamp(FIRST, MOST);
                    tokio::time::sleep(self.backoff).await;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn at_the_cap_the_oldest_idle_connection_is_evicted_and_busy_ones_are_kept() {
        let conns = Connections::new(2);
        let first = conns.open(true).expect("room");
        let _busy = first.busy_counter().enter();
        let second = conns.open(true).expect("room");
        let third = conns.open(true).expect("evicts the idle second");
        assert!(second.close.is_cancelled() && !first.close.is_cancelled());
        assert_eq!(conns.len(), 2);
        let _also_busy = third.busy_counter().enter();
        assert!(conns.open(true).is_none(), "all busy: refused");
        drop(first);
        assert_eq!(conns.len(), 1);
    }

    #[test]
    fn unevictable_connections_are_never_closed_for_room() {
        let conns = Connections::new(1);
        let grpc = conns.open(false).expect("room");
        assert!(conns.open(true).is_none());
        assert!(!grpc.close.is_cancelled());
        conns.close_all();
        assert!(grpc.close.is_cancelled());
    }
}
