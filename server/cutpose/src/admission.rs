//! A request's place among the requests in flight.
//!
//! A transport takes the place *before* it reads a request's body ([`Service::admit`]), so
//! bodies in memory are bounded by `max_in_flight` and an overloaded server answers 429
//! without reading anything; it then runs its handler inside [`scope`], and the service's
//! blocking work takes that place ([`take_scoped`]) instead of asking for a second one.
//! The place is held until the blocking work really ends, even past the request's
//! deadline, so the memory of work that cannot be interrupted stays bounded too.
//!
//! [`Service::admit`]: crate::service::Service::admit

use std::cell::RefCell;
use std::future::Future;

use prometheus::IntGauge;
use tokio::sync::OwnedSemaphorePermit;

/// One place among the requests in flight, counted in the in-flight gauge; freed on drop.
#[derive(Debug)]
pub struct Admission {
    _permit: OwnedSemaphorePermit,
    gauge: IntGauge,
}

impl Admission {
    /// Holds `permit` and counts it in `gauge`.
    pub fn new(permit: OwnedSemaphorePermit, gauge: IntGauge) -> Self {
        gauge.inc();
        Self { _permit: permit, gauge }
    }
}

impl Drop for Admission {
    fn drop(&mut self) {
        self.gauge.dec();
    }
}

tokio::task_local! {
    static ADMITTED: RefCell<Option<Admission>>;
}

/// Runs `fut` holding `admission`: the first blocking call of the service inside it uses
/// this place; if none does, it is freed when `fut` ends.
pub async fn scope<F: Future>(admission: Admission, fut: F) -> F::Output {
    ADMITTED.scope(RefCell::new(Some(admission)), fut).await
}

/// The place taken by the transport for the current request, if any (once).
pub fn take_scoped() -> Option<Admission> {
    ADMITTED.try_with(|cell| cell.borrow_mut().take()).ok().flatten()
}
