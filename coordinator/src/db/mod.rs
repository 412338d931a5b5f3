//! The coordinator's SQLite state: one pool in WAL mode, migrations from `migrations/`, and
//! one function per statement in the files below. Every state change is a guarded UPDATE whose
//! zero-row outcome the caller turns into a typed [`DbError::Conflict`].

pub mod datasets;
pub mod events;
pub mod jobs;
pub mod results;
pub mod runs;
pub mod workers;

use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{Sqlite, SqlitePool, Transaction};
use std::str::FromStr;
use std::time::Duration;

/// A transaction on the coordinator database.
pub type Tx<'a> = Transaction<'a, Sqlite>;

/// Why a database call failed.
#[derive(Debug, thiserror::Error)]
pub enum DbError {
    /// The row is not in the state (or lease) the transition requires.
    #[error("conflict: {0}")]
    Conflict(String),
    #[error("not found: {0}")]
    NotFound(String),
    /// The request's values are wrong; the message says how.
    #[error("{0}")]
    Invalid(String),
    /// The database itself failed; its text stays in the logs.
    #[error("database: {0}")]
    Sqlx(#[from] sqlx::Error),
    #[error("migration: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// A stored JSON document did not parse (a bug or a hand-edited database).
    #[error("stored json: {0}")]
    Json(#[from] serde_json::Error),
}

/// The current time in Unix milliseconds.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|elapsed| elapsed.as_millis() as i64)
        .unwrap_or(0)
}

/// Opens (creating if needed) the database at a path or `sqlite:` URL, in WAL mode, and runs
/// the migrations. `sqlite::memory:` gives a private in-memory database (one connection).
pub async fn open(database: &str) -> Result<SqlitePool, DbError> {
    let memory = database.contains(":memory:") || database.contains("mode=memory");
    let url = if database.starts_with("sqlite:") {
        database.to_string()
    } else {
        if let Some(parent) = std::path::Path::new(database).parent()
            && !parent.as_os_str().is_empty()
        {
            std::fs::create_dir_all(parent).map_err(sqlx::Error::Io)?;
        }
        format!("sqlite://{database}")
    };
    let mut options = SqliteConnectOptions::from_str(&url)?
        .create_if_missing(true)
        .foreign_keys(true)
        .busy_timeout(Duration::from_secs(10))
        .synchronous(SqliteSynchronous::Normal);
    if !memory {
        options = options.journal_mode(SqliteJournalMode::Wal);
    }
    let pool = SqlitePoolOptions::new()
        .max_connections(if memory { 1 } else { 8 })
        .connect_with(options)
        .await?;
    migrate(&pool).await?;
    Ok(pool)
}

/// Begins a transaction that will write. On SQLite it is `BEGIN IMMEDIATE`: the write lock is
/// taken at the start, waiting out the busy timeout for it. A deferred transaction that reads
/// first and writes later instead fails at its first write with `SQLITE_BUSY_SNAPSHOT` (517,
/// "database is locked", no wait) whenever another connection committed in between, which a
/// demo's workers registering while the synth dataset is created did (CI, 2026-12-18).
pub async fn begin_write(pool: &SqlitePool) -> Result<Tx<'static>, sqlx::Error> {
    pool.begin_with("BEGIN IMMEDIATE").await
}

/// Runs the migrations of `migrations/`.
pub async fn migrate(pool: &SqlitePool) -> Result<(), DbError> {
    sqlx::migrate!("../migrations").run(pool).await?;
    Ok(())
}

/// A fresh database in a temporary folder (file-backed, WAL, several connections).
#[cfg(test)]
pub async fn open_temp() -> (tempfile::TempDir, SqlitePool) {
    let folder = tempfile::tempdir().unwrap();
    let path = folder.path().join("test.db");
    let pool = open(path.to_str().unwrap()).await.unwrap();
    (folder, pool)
}

#[cfg(test)]
mod migration_tests;
#[cfg(test)]
mod state_sql_tests;
#[cfg(test)]
mod transaction_tests;
