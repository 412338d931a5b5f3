//! Starting the coordinator: open the database, bind, serve the API and run the reaper. Used by
//! `serve` and by anything that needs a coordinator in-process (the demo, tests).

use crate::app::app;
use crate::config::ServeConfig;
use crate::state::AppState;
use crate::{db, leases};
use std::net::SocketAddr;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// A running coordinator; dropping it does not stop it, [`RunningServer::shutdown`] does.
pub struct RunningServer {
    /// The address it listens on (the real port when asked for port 0).
    pub addr: SocketAddr,
    pub state: AppState,
    stop: Option<oneshot::Sender<()>>,
    serve: JoinHandle<std::io::Result<()>>,
    reaper: JoinHandle<()>,
    /// The tasks that carry wake-ups between coordinators (PostgreSQL only).
    wakeup_tasks: Vec<JoinHandle<()>>,
}

impl RunningServer {
    /// `http://addr`.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Stops accepting, finishes open requests, stops the reaper.
    pub async fn shutdown(mut self) -> anyhow::Result<()> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        self.reaper.abort();
        for task in &self.wakeup_tasks {
            task.abort();
        }
        (&mut self.serve).await??;
        Ok(())
    }

    /// Serves until the process gets Ctrl-C or SIGTERM.
    pub async fn serve_until_signal(self) -> anyhow::Result<()> {
        shutdown_signal().await;
        tracing::info!("shutting down");
        self.shutdown().await
    }
}

/// Opens the database and starts serving on `config.listen`.
pub async fn start(config: &ServeConfig, token: &str) -> anyhow::Result<RunningServer> {
    let pool = db::open(&config.database).await?;
    let listener = tokio::net::TcpListener::bind(config.listen).await?;
    let addr = listener.local_addr()?;
    // Workers are told this URL at registration, so a local folder is given as its absolute path.
    let store = nrgs_store::Store::shareable_url(&config.store)
        .and_then(|url| nrgs_store::Store::open(&url))
        .map_err(|error| anyhow::anyhow!("--store {}: {error}", config.store))?;
    let mut state = AppState::new(pool.clone(), config.timings.clone(), token, store);
    state.open_reads = addr.ip().is_loopback();
    state.max_body_bytes = config.max_body_bytes;
    let mut wakeup_tasks = Vec::new();
    if db::Backend::of(&pool) == db::Backend::Postgres {
        let (wakeups, tasks) =
            crate::wakeups::Wakeups::over_postgres(pool.clone(), &config.database);
        state.wakeups = wakeups;
        wakeup_tasks = tasks;
    }
    let reaper = leases::spawn_reaper(pool, config.timings.clone(), state.wakeups.clone());
    let (stop, stopped) = oneshot::channel::<()>();
    let router = app(state.clone());
    let serve = tokio::spawn(async move {
        axum::serve(listener, router)
            .with_graceful_shutdown(async move {
                let _ = stopped.await;
            })
            .await
    });
    tracing::info!(%addr, database = %db::redacted(&config.database), store = %state.store.url(), "coordinator listening");
    Ok(RunningServer {
        addr,
        state,
        stop: Some(stop),
        serve,
        reaper,
        wakeup_tasks,
    })
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut signal) => {
                signal.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => {},
        _ = terminate => {},
    }
}
