//! The coordinator's state: SQLite (one file in WAL mode, the default) or PostgreSQL, chosen by
//! the URL, through one `sqlx::AnyPool`. Migrations per backend live in `migrations/sqlite/`
//! and `migrations/postgres/`. The SQL is written once, in the dialect both accept (`$N`
//! placeholders, `ON CONFLICT`, `CASE` for scalar min/max, integers for flags); the one
//! statement that differs, the claim, is chosen by [`Backend`]. Every state change is a
//! guarded UPDATE whose zero-row outcome the caller turns into a typed [`DbError::Conflict`].

pub mod cycle;
pub mod datasets;
pub mod events;
pub mod jobs;
pub mod results;
pub mod runs;
pub mod workers;
pub mod writer;

use futures::future::BoxFuture;
use futures::stream::BoxStream;
use sqlx::any::{AnyPoolOptions, AnyQueryResult, AnyRow, AnyStatement, AnyTypeInfo};
use sqlx::{Any, AnyPool, Describe, Either, Execute, Executor, SqlStr, Transaction};
use std::time::Duration;

/// The coordinator's database (SQLite or PostgreSQL): a pool for reads and the pool that
/// writes go to. Statements run on it (`query(…).fetch_all(&pool)`) and its `AnyPool` methods
/// (through `Deref`) are the read pool's; writes go through [`begin_write`], or run on [`Pool::writes`] after
/// taking their turn at [`write_gate`].
///
/// On a SQLite file the writes have a pool of their own with a single connection. SQLite
/// admits one writer at a time, so more write connections only wait for each other; with one,
/// each write is a single hand-off to one connection's thread, where a pool of eight spread
/// them over eight threads (`cargo bench -p nrgs-coordinator --bench leases`, docs/benchmarks.md
/// §leases). The read connections are opened `query_only`: a write that took the wrong pool
/// fails at once instead of waiting for the lock. On PostgreSQL, and on an in-memory SQLite
/// database (one connection), both are the same pool.
///
/// A SQLite file also has a [writer thread](writer) with a connection of its own, where the
/// lease cycle's transactions run ([`cycle`]).
#[derive(Debug, Clone)]
pub struct Pool {
    reads: AnyPool,
    writes: AnyPool,
    writer: Option<std::sync::Arc<writer::Writer>>,
}

impl Pool {
    /// One pool for reads and writes.
    fn shared(pool: AnyPool) -> Pool {
        Pool {
            reads: pool.clone(),
            writes: pool,
            writer: None,
        }
    }

    /// The writer thread of a SQLite file (`None` on PostgreSQL and in memory).
    pub fn writer(&self) -> Option<&writer::Writer> {
        self.writer.as_deref()
    }

    /// The pool writes run on: [`begin_write`] takes its connections here, and a single-statement
    /// write runs on it after taking its turn at [`write_gate`].
    pub fn writes(&self) -> &AnyPool {
        &self.writes
    }

    /// Closes both pools and the writer thread.
    pub async fn close(&self) {
        if let Some(writer) = &self.writer {
            writer.close();
        }
        self.writes.close().await;
        self.reads.close().await;
    }
}

impl std::ops::Deref for Pool {
    type Target = AnyPool;
    fn deref(&self) -> &AnyPool {
        &self.reads
    }
}

/// Reads run on the read pool, as `&AnyPool` would run them.
impl<'p> Executor<'p> for &'p Pool {
    type Database = Any;

    fn fetch_many<'e, 'q: 'e, E>(
        self,
        query: E,
    ) -> BoxStream<'e, Result<Either<AnyQueryResult, AnyRow>, sqlx::Error>>
    where
        'p: 'e,
        E: 'q + Execute<'q, Any>,
    {
        (&self.reads).fetch_many(query)
    }

    fn fetch_optional<'e, 'q: 'e, E>(
        self,
        query: E,
    ) -> BoxFuture<'e, Result<Option<AnyRow>, sqlx::Error>>
    where
        'p: 'e,
        E: 'q + Execute<'q, Any>,
    {
        (&self.reads).fetch_optional(query)
    }

    fn prepare_with<'e>(
        self,
        sql: SqlStr,
        parameters: &'e [AnyTypeInfo],
    ) -> BoxFuture<'e, Result<AnyStatement, sqlx::Error>>
    where
        'p: 'e,
    {
        (&self.reads).prepare_with(sql, parameters)
    }

    fn describe<'e>(self, sql: SqlStr) -> BoxFuture<'e, Result<Describe<Any>, sqlx::Error>>
    where
        'p: 'e,
    {
        (&self.reads).describe(sql)
    }
}

/// A transaction on the coordinator database.
pub type Tx<'a> = Transaction<'a, Any>;

/// Which engine a pool talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

impl Backend {
    /// The backend a database argument names: `postgres://` / `postgresql://` URLs are
    /// PostgreSQL; anything else is a SQLite path or `sqlite:` URL.
    pub fn of_url(database: &str) -> Backend {
        if database.starts_with("postgres://") || database.starts_with("postgresql://") {
            Backend::Postgres
        } else {
            Backend::Sqlite
        }
    }

    /// The backend of an open pool.
    pub fn of(pool: &Pool) -> Backend {
        Backend::of_url(pool.connect_options().database_url.as_str())
    }
}
/// A flag column as stored: an integer, 0 or 1, on both backends (the Any driver decodes
/// SQLite's integers as integers only). Rows read it into a `bool` with
/// `#[sqlx(try_from = "IntFlag")]`; statements bind `i64::from(flag)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, sqlx::Type)]
#[sqlx(transparent)]
pub struct IntFlag(pub i64);

impl From<IntFlag> for bool {
    fn from(flag: IntFlag) -> bool {
        flag.0 != 0
    }
}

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
    /// SQLite failed on the [writer thread](writer); its text stays in the logs.
    #[error("database: {0}")]
    Sqlite(#[from] rusqlite::Error),
    /// The database could not be opened at all (unreachable server, bad credentials, a
    /// missing database, an unwritable path).
    #[error("cannot open the database {url}: {message}")]
    Connect { url: String, message: String },
    #[error("migration: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    /// A stored JSON document did not parse (a bug or a hand-edited database).
    #[error("stored json: {0}")]
    Json(#[from] serde_json::Error),
}

/// Whether a database error means the database is out of reach for now (a PostgreSQL server
/// stopped or restarting, the pool unable to connect within its timeout), as opposed to a
/// failing statement. The API answers these with 503 so that workers retry, and the pool
/// reconnects by itself when the server is back.
pub fn is_unavailable(error: &sqlx::Error) -> bool {
    match error {
        sqlx::Error::PoolTimedOut | sqlx::Error::PoolClosed | sqlx::Error::Io(_) => true,
        sqlx::Error::Tls(_) | sqlx::Error::Protocol(_) => true,
        sqlx::Error::Database(database) => database.code().is_some_and(|code| {
            // Class 08: connection exception; 57P01-57P03: admin shutdown, crash shutdown,
            // cannot connect now (starting up or shutting down).
            code.starts_with("08") || matches!(code.as_ref(), "57P01" | "57P02" | "57P03")
        }),
        _ => false,
    }
}

/// The current time in Unix milliseconds.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|elapsed| elapsed.as_millis() as i64)
        .unwrap_or(0)
}

/// A database URL as it may be printed: the password, if any, replaced by `***`.
pub fn redacted(database: &str) -> String {
    match url::Url::parse(database) {
        Ok(mut url) if url.password().is_some() => {
            let _ = url.set_password(Some("***"));
            url.to_string()
        }
        _ => database.to_string(),
    }
}

/// How long a request waits for a pooled connection before the database counts as
/// unavailable (the API then answers 503).
const ACQUIRE_TIMEOUT: Duration = Duration::from_secs(5);

/// Opens the database and runs its migrations. `postgres://…` opens PostgreSQL (the database
/// must exist); anything else is a SQLite path or `sqlite:` URL, created if needed and opened
/// in WAL mode, with `sqlite::memory:` a private in-memory database (one connection).
pub async fn open(database: &str) -> Result<Pool, DbError> {
    sqlx::any::install_default_drivers();
    let pool = match Backend::of_url(database) {
        Backend::Postgres => Pool::shared(
            AnyPoolOptions::new()
                .max_connections(16)
                .acquire_timeout(ACQUIRE_TIMEOUT)
                .connect(database)
                .await
                .map_err(|error| DbError::Connect {
                    url: redacted(database),
                    message: error.to_string(),
                })?,
        ),
        Backend::Sqlite => open_sqlite(database).await?,
    };
    migrate(&pool).await?;
    Ok(pool)
}

/// Read connections of a SQLite file.
const SQLITE_READ_CONNECTIONS: u32 = 8;

async fn open_sqlite(database: &str) -> Result<Pool, DbError> {
    let memory = database.contains(":memory:") || database.contains("mode=memory");
    let url = if database.starts_with("sqlite:") {
        database.to_string()
    } else {
        if let Some(parent) = std::path::Path::new(database).parent()
            && !parent.as_os_str().is_empty()
        {
            std::fs::create_dir_all(parent).map_err(sqlx::Error::Io)?;
        }
        format!("sqlite://{database}?mode=rwc")
    };
    // The Any driver takes SQLite's options from the URL only; the rest are set per connection.
    // mmap: a connection re-reads its pages after another one wrote (its page cache is
    // dropped), and mapped pages are read without a copy through pread.
    const MEMORY: &str = "PRAGMA foreign_keys = ON; PRAGMA busy_timeout = 10000;";
    const FILE: &str = "PRAGMA foreign_keys = ON; PRAGMA busy_timeout = 10000; \
        PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL; PRAGMA mmap_size = 268435456;";
    const READ_ONLY: &str = "PRAGMA foreign_keys = ON; PRAGMA busy_timeout = 10000; \
        PRAGMA journal_mode = WAL; PRAGMA mmap_size = 268435456; PRAGMA query_only = ON;";
    let connect = |connections: u32, pragmas: &'static str| {
        let url = url.clone();
        async move {
            AnyPoolOptions::new()
                .max_connections(connections)
                .acquire_timeout(ACQUIRE_TIMEOUT)
                // sqlx pings a pooled connection on every acquire by default, which for SQLite
                // is one more round trip to the connection's thread per statement or
                // transaction; an in-process SQLite handle does not go stale as a socket does.
                .test_before_acquire(false)
                .after_connect(move |connection, _| {
                    Box::pin(async move {
                        connection.execute(pragmas).await?;
                        Ok(())
                    })
                })
                .connect(&url)
                .await
                .map_err(|error| DbError::Connect {
                    url: url.clone(),
                    message: error.to_string(),
                })
        }
    };
    if memory {
        return Ok(Pool::shared(connect(1, MEMORY).await?));
    }
    // The write connection first: it creates the file and puts it in WAL mode.
    let writes = connect(1, FILE).await?;
    let reads = connect(SQLITE_READ_CONNECTIONS, READ_ONLY).await?;
    let options: sqlx::sqlite::SqliteConnectOptions = url.parse()?;
    let gate = gate(writes.connect_options().database_url.as_str());
    let writer = writer::Writer::open(options.get_filename(), gate)?;
    Ok(Pool {
        reads,
        writes,
        writer: Some(std::sync::Arc::new(writer)),
    })
}

/// Begins a transaction that will write, after this process's writers before it
/// ([`write_gate`]). On SQLite it is `BEGIN IMMEDIATE`: the write lock is taken at the start.
/// A deferred transaction that reads first and writes later instead fails at its first write
/// with `SQLITE_BUSY_SNAPSHOT` (517, "database is locked", no wait) whenever another
/// connection committed in between, which a demo's workers registering while the synth
/// dataset is created did (CI, 2026-12-18). PostgreSQL's row locks need nothing of the kind.
pub async fn begin_write(pool: &Pool) -> Result<WriteTx, sqlx::Error> {
    let gate = write_gate(pool).await;
    let tx = match Backend::of(pool) {
        Backend::Sqlite => pool.writes.begin_with("BEGIN IMMEDIATE").await?,
        Backend::Postgres => pool.writes.begin().await?,
    };
    Ok(WriteTx { tx, _gate: gate })
}

/// A write transaction holding its turn at the [`write_gate`] until it commits or rolls back
/// (or is dropped). It derefs to the [`Tx`] the `db` functions take.
pub struct WriteTx {
    // Declared first so that a dropped transaction lets go of its connection before the gate
    // opens.
    tx: Tx<'static>,
    _gate: Option<tokio::sync::OwnedMutexGuard<()>>,
}

impl WriteTx {
    pub async fn commit(self) -> Result<(), sqlx::Error> {
        self.tx.commit().await
    }

    pub async fn rollback(self) -> Result<(), sqlx::Error> {
        self.tx.rollback().await
    }
}

impl std::ops::Deref for WriteTx {
    type Target = Tx<'static>;
    fn deref(&self) -> &Tx<'static> {
        &self.tx
    }
}

impl std::ops::DerefMut for WriteTx {
    fn deref_mut(&mut self) -> &mut Tx<'static> {
        &mut self.tx
    }
}

/// This process's turn to write to a SQLite database (`None` on PostgreSQL, whose writers do
/// not exclude each other). SQLite lets one connection write at a time, and one that finds the
/// lock taken waits in SQLite's busy handler, which sleeps 1, 2, 5, 10, … up to 100 ms between
/// tries whatever the holder does: with 8 clients cycling leases, the pool's connections slept
/// 15 s in 7 s of wall time (2066 sleeps of 7.4 ms on average, measured with strace,
/// 2026-12-22). Writers that queue here instead start the moment the one before them commits.
/// Another process writing the same file (a second `serve` on SQLite, which is not supported,
/// or a hand-run `sqlite3`) still meets the busy handler. Every write of the coordinator, a
/// transaction ([`begin_write`]) or a single statement (then run on [`Pool::writes`]), takes
/// its turn here.
pub async fn write_gate(pool: &Pool) -> Option<tokio::sync::OwnedMutexGuard<()>> {
    let options = pool.connect_options();
    let url = options.database_url.as_str();
    // An in-memory database has one connection, which is its own gate.
    if Backend::of(pool) == Backend::Postgres
        || url.contains(":memory:")
        || url.contains("mode=memory")
    {
        return None;
    }
    Some(gate(url).lock_owned().await)
}

/// The write gate of the SQLite database at `url`: one per database, shared by the pools
/// opened on it and its [writer thread](writer).
fn gate(url: &str) -> std::sync::Arc<tokio::sync::Mutex<()>> {
    use std::collections::HashMap;
    use std::sync::{Arc, LazyLock, Mutex};
    type Gates = Mutex<HashMap<String, Arc<tokio::sync::Mutex<()>>>>;
    static GATES: LazyLock<Gates> = LazyLock::new(Default::default);
    GATES
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner())
        .entry(url.to_string())
        .or_default()
        .clone()
}

/// Runs the backend's migrations (`migrations/sqlite/` or `migrations/postgres/`).
pub async fn migrate(pool: &Pool) -> Result<(), DbError> {
    match Backend::of(pool) {
        Backend::Sqlite => {
            sqlx::migrate!("../migrations/sqlite")
                .run(pool.writes())
                .await?
        }
        Backend::Postgres => {
            sqlx::migrate!("../migrations/postgres")
                .run(pool.writes())
                .await?
        }
    }
    Ok(())
}

/// A fresh database in a temporary folder (file-backed, WAL, several connections).
#[cfg(test)]
pub async fn open_temp() -> (tempfile::TempDir, Pool) {
    let folder = tempfile::tempdir().unwrap();
    let path = folder.path().join("test.db");
    let pool = open(path.to_str().unwrap()).await.unwrap();
    (folder, pool)
}

/// Creates an empty database `<prefix>_<pid>_<ms>_<n>` on the PostgreSQL server of `server`
/// (a URL of any database there) and returns its URL: each test or benchmark part gets its
/// own, so they run side by side without sharing rows.
pub async fn create_database(server: &str, prefix: &str) -> Result<String, DbError> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    sqlx::any::install_default_drivers();
    let name = format!(
        "{prefix}_{}_{}_{}",
        std::process::id(),
        now_ms(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    );
    let connect = |message: String| DbError::Connect {
        url: redacted(server),
        message,
    };
    let admin = AnyPoolOptions::new()
        .max_connections(1)
        .connect(server)
        .await
        .map_err(|error| connect(error.to_string()))?;
    admin
        .execute(sqlx::AssertSqlSafe(format!("CREATE DATABASE {name}")))
        .await?;
    admin.close().await;
    let mut url = url::Url::parse(server).map_err(|error| connect(error.to_string()))?;
    url.set_path(&name);
    Ok(url.to_string())
}

/// A fresh, empty PostgreSQL database on the server of `NRGS_TEST_POSTGRES_URL`, migrated;
/// `None` when the variable is not set. Each call creates its own database (`nrgs_test_<n>`),
/// so tests run in parallel without sharing rows; the server is a throwaway one (CI's is
/// deleted with its folder), so nothing drops them.
#[cfg(test)]
pub async fn open_temp_postgres() -> Option<Pool> {
    let server = std::env::var("NRGS_TEST_POSTGRES_URL").ok()?;
    let url = create_database(&server, "nrgs_test")
        .await
        .unwrap_or_else(|error| panic!("NRGS_TEST_POSTGRES_URL={server}: {error}"));
    Some(open(&url).await.unwrap())
}

/// Runs a database test once per backend: `sqlite` on a fresh file always, `postgres` on a
/// fresh database when `NRGS_TEST_POSTGRES_URL` is set (it passes, saying so, when not). The
/// body gets the pool as `$pool`. This is the conformance suite: every test written with it
/// holds on both engines.
#[cfg(test)]
macro_rules! conformance {
    ($(#[$meta:meta])* async fn $name:ident($pool:ident) $body:block) => {
        $(#[$meta])*
        mod $name {
            #[allow(unused_imports)]
            use super::*;

            async fn case($pool: $crate::db::Pool) $body

            #[tokio::test]
            async fn sqlite() {
                let (_folder, pool) = $crate::db::open_temp().await;
                case(pool).await
            }

            #[tokio::test]
            async fn postgres() {
                match $crate::db::open_temp_postgres().await {
                    Some(pool) => case(pool).await,
                    None => eprintln!("skipped: NRGS_TEST_POSTGRES_URL is not set"),
                }
            }
        }
    };
}
#[cfg(test)]
pub(crate) use conformance;

#[cfg(test)]
mod migration_tests;
#[cfg(test)]
mod schema_tests;
#[cfg(test)]
mod state_sql_tests;
#[cfg(test)]
mod transaction_tests;
