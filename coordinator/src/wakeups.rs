//! Wake-ups of waiting lease requests. A long poll (`POST /api/leases` with `wait_ms`) sleeps
//! until work may have become runnable: a run submitted, a job completed, failed, released or
//! retried, an expired lease requeued. In one process a [`Notify`] carries that. Several
//! coordinators on one PostgreSQL database also tell each other, with `NOTIFY nrgs_work` sent
//! for each local wake-up (coalesced) and a `LISTEN nrgs_work` connection per coordinator that
//! wakes its own waiters. A lost notification costs latency only: every waiter also re-checks
//! the database every `--poll-ms`.

use crate::db::Pool;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{Notify, mpsc};
use tokio::task::JoinHandle;

/// The PostgreSQL channel the coordinators share.
pub const CHANNEL: &str = "nrgs_work";

/// Wakes this coordinator's waiting lease requests, and the other coordinators' too when they
/// share a PostgreSQL database.
#[derive(Clone, Debug)]
pub struct Wakeups {
    local: Arc<Notify>,
    broadcast: Option<mpsc::UnboundedSender<()>>,
}

impl Default for Wakeups {
    fn default() -> Self {
        Wakeups::local()
    }
}

impl Wakeups {
    /// Wake-ups within this process only (SQLite: one coordinator).
    pub fn local() -> Wakeups {
        Wakeups {
            local: Arc::new(Notify::new()),
            broadcast: None,
        }
    }

    /// What waiting lease requests wait on.
    pub fn notify(&self) -> &Arc<Notify> {
        &self.local
    }

    /// Work may have become runnable: wake the waiters here and, over PostgreSQL, everywhere.
    pub fn wake(&self) {
        self.local.notify_waiters();
        if let Some(broadcast) = &self.broadcast {
            let _ = broadcast.send(());
        }
    }

    /// Wake-ups shared over the PostgreSQL database at `url` (the pool's): returns them and
    /// the two tasks that carry them (sender and listener), to abort at shutdown.
    pub fn over_postgres(pool: Pool, url: &str) -> (Wakeups, Vec<JoinHandle<()>>) {
        let local = Arc::new(Notify::new());
        let (broadcast, mut wakes) = mpsc::unbounded_channel::<()>();
        let sender = tokio::spawn(async move {
            while wakes.recv().await.is_some() {
                // Everything queued meanwhile is one notification.
                while wakes.try_recv().is_ok() {}
                if let Err(error) = sqlx::query("NOTIFY nrgs_work").execute(&pool).await {
                    tracing::warn!(%error, "NOTIFY {CHANNEL} failed; other coordinators poll");
                }
            }
        });
        let url = url.to_string();
        let woken = local.clone();
        let listener = tokio::spawn(async move {
            loop {
                match listen(&url, &woken).await {
                    Ok(()) => {}
                    Err(error) => tracing::warn!(
                        %error,
                        "LISTEN {CHANNEL}: connection lost; reconnecting in 1 s"
                    ),
                }
                // Whatever was missed meanwhile: let the waiters look.
                woken.notify_waiters();
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        });
        (
            Wakeups {
                local,
                broadcast: Some(broadcast),
            },
            vec![sender, listener],
        )
    }
}

/// Listens on [`CHANNEL`] and wakes `woken`'s waiters for each notification, until the
/// connection fails.
async fn listen(url: &str, woken: &Notify) -> Result<(), sqlx::Error> {
    let mut listener = sqlx::postgres::PgListener::connect(url).await?;
    listener.listen(CHANNEL).await?;
    tracing::info!("listening for other coordinators' wake-ups on {CHANNEL}");
    loop {
        // `None`: the connection was lost; the next call reconnects and listens again.
        if listener.try_recv().await?.is_none() {
            tracing::warn!("LISTEN {CHANNEL}: connection lost; reconnecting");
        }
        woken.notify_waiters();
    }
}
