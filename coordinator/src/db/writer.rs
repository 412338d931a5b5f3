//! SQLite's writer thread: on a SQLite file, the lease cycle's write transactions (the claim,
//! the heartbeat, the completion: [`super::cycle`]) run here, each whole on this thread's own
//! connection, and the ones that arrive together share one commit.
//!
//! Why (docs/benchmarks.md §leases): through sqlx, every statement of a transaction is a round
//! trip to its connection's thread, two thread wake-ups, while the write lock is held; a cycle
//! is 14 statements. And SQLite's own cost is mostly the commit: each one writes every page it
//! changed to the WAL, one `pwrite` per frame, and the cycle's transactions change the same
//! pages (the jobs indexes, the events table's last page). A request here is one hand-off each
//! way, and a batch of requests is one `BEGIN IMMEDIATE … COMMIT`.
//!
//! Every request gets the outcome its own transaction would have had:
//! - it is answered only after the commit that holds it, so an answer means the change is in
//!   the database;
//! - when a body fails (an `Err`, or a panic) the whole batch is rolled back and each of its
//!   requests runs again, alone, in a transaction of its own, in the same order; the one that
//!   failed then rolls back alone and is answered with its error. Bodies are `Fn` for this. A
//!   failure costs a replay; the usual refusals (a stale token, no runnable job) are `Ok`
//!   answers that write nothing and cost nothing.
//!
//! (Savepoints per request would do the same without a replay, but they cost each request a
//! statement journal of every page it touches: 10 % of this thread, measured;
//! docs/benchmarks.md §leases.)
//!
//! The thread takes its turn at the process's [write gate](super::write_gate) for each batch,
//! so the writes that still go through sqlx (scheduling, cancels, the reaper) never meet its
//! transactions in SQLite's busy handler. A caller must not hold the gate while it waits here.

use super::DbError;
use std::panic::AssertUnwindSafe;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use tokio::sync::oneshot;

/// Requests one commit takes at most: a batch holds the write lock for its whole length.
const MAX_BATCH: usize = 64;

/// The connection's settings: those of the sqlx write connection (`db::open_sqlite`), which
/// created the file and put it in WAL mode before this one opens, and `temp_store = MEMORY`:
/// a statement journal that outgrows SQLite's 64 KiB in-memory default stays in memory
/// instead of going to a temporary file created, written and deleted for the batch (which
/// savepoints per request did, measured).
const PRAGMAS: &str = "PRAGMA foreign_keys = ON; PRAGMA busy_timeout = 10000; \
    PRAGMA synchronous = NORMAL; PRAGMA temp_store = MEMORY;";

/// Prepared statements the connection keeps: the cycle's (about a dozen) and the metric
/// inserts of a few sizes.
const STATEMENT_CACHE: usize = 64;

/// A request: its transaction body, its outcome, and where the outcome goes.
trait Request: Send {
    /// Runs the body on the thread's connection, inside a transaction; `false` when it failed.
    /// It may run twice (a replay); the second outcome replaces the first.
    fn run(&mut self, connection: &rusqlite::Connection) -> bool;
    /// The transaction around a body that succeeded could not begin or commit.
    fn fail(&mut self, error: &rusqlite::Error);
    /// Sends the outcome.
    fn answer(self: Box<Self>);
}

struct Pending<T, F> {
    body: F,
    result: Option<Result<T, DbError>>,
    reply: oneshot::Sender<Result<T, DbError>>,
}

impl<T, F> Request for Pending<T, F>
where
    T: Send,
    F: Fn(&rusqlite::Connection) -> Result<T, DbError> + Send,
{
    fn run(&mut self, connection: &rusqlite::Connection) -> bool {
        let result = std::panic::catch_unwind(AssertUnwindSafe(|| (self.body)(connection)))
            .unwrap_or_else(|panic| {
                let what = panic
                    .downcast_ref::<&str>()
                    .map(|text| text.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                Err(internal(format!("a write transaction panicked: {what}")))
            });
        let ok = result.is_ok();
        self.result = Some(result);
        ok
    }

    fn fail(&mut self, error: &rusqlite::Error) {
        if !matches!(self.result, Some(Err(_))) {
            self.result = Some(Err(DbError::Sqlite(copy(error))));
        }
    }

    fn answer(self: Box<Self>) {
        let result = self
            .result
            .unwrap_or_else(|| Err(internal("a write request never ran".into())));
        // The caller may have gone (its request was cancelled); the change stands.
        let _ = self.reply.send(result);
    }
}

/// The thread and the way to it. Dropping the last handle (or [`Writer::close`]) lets the
/// thread finish the requests it has and close its connection.
#[derive(Debug)]
pub struct Writer {
    sender: Mutex<Option<mpsc::Sender<Box<dyn Request>>>>,
    counters: Arc<Counters>,
}

/// What the writer has done since it opened.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct WriterStats {
    /// Batches, each one transaction (or, replayed, one per request).
    pub batches: u64,
    /// Requests in them.
    pub requests: u64,
    /// Batches replayed request by request because a body failed.
    pub replays: u64,
}

#[derive(Debug, Default)]
struct Counters {
    batches: AtomicU64,
    requests: AtomicU64,
    replays: AtomicU64,
}

impl Writer {
    /// Opens the writer's connection to the SQLite file at `path` and starts its thread;
    /// `gate` is the process's write gate of that file.
    pub fn open(path: &Path, gate: Arc<tokio::sync::Mutex<()>>) -> Result<Writer, DbError> {
        let connect = |error: rusqlite::Error| DbError::Connect {
            url: path.display().to_string(),
            message: error.to_string(),
        };
        let connection = rusqlite::Connection::open_with_flags(
            path,
            rusqlite::OpenFlags::SQLITE_OPEN_READ_WRITE | rusqlite::OpenFlags::SQLITE_OPEN_NO_MUTEX,
        )
        .map_err(connect)?;
        connection.execute_batch(PRAGMAS).map_err(connect)?;
        // The query planner's stability guarantee: a statement is planned once, at prepare.
        // Without it, SQLite re-prepares some cached statements on every new binding (it
        // hopes for a better plan from the value), which cost 5 % of this thread.
        connection
            .set_db_config(
                rusqlite::config::DbConfig::SQLITE_DBCONFIG_ENABLE_QPSG,
                true,
            )
            .map_err(connect)?;
        connection.set_prepared_statement_cache_capacity(STATEMENT_CACHE);
        let (sender, receiver) = mpsc::channel::<Box<dyn Request>>();
        let counters = Arc::new(Counters::default());
        let counted = counters.clone();
        std::thread::Builder::new()
            .name("nrgs-sqlite-writer".into())
            .spawn(move || serve(connection, receiver, gate, &counted))
            .map_err(|error| DbError::Connect {
                url: path.display().to_string(),
                message: format!("cannot start the writer thread: {error}"),
            })?;
        Ok(Writer {
            sender: Mutex::new(Some(sender)),
            counters,
        })
    }

    /// What the writer has done so far.
    pub fn stats(&self) -> WriterStats {
        WriterStats {
            batches: self.counters.batches.load(Ordering::Relaxed),
            requests: self.counters.requests.load(Ordering::Relaxed),
            replays: self.counters.replays.load(Ordering::Relaxed),
        }
    }

    /// Runs `body` as one write transaction on the writer's connection and returns what it
    /// returned, once its batch has committed. An `Err` from the body rolls back what the body
    /// wrote, and only that. The body may run twice (see the module's notes), so it must not
    /// act outside the transaction. After [`Writer::close`] it answers `PoolClosed`, as sqlx's
    /// pools do.
    pub async fn run<T, F>(&self, body: F) -> Result<T, DbError>
    where
        T: Send + 'static,
        F: Fn(&rusqlite::Connection) -> Result<T, DbError> + Send + 'static,
    {
        let (reply, answer) = oneshot::channel();
        let request = Box::new(Pending {
            body,
            result: None,
            reply,
        });
        let sent = match &*self
            .sender
            .lock()
            .unwrap_or_else(|poison| poison.into_inner())
        {
            Some(sender) => sender.send(request).is_ok(),
            None => false,
        };
        if !sent {
            return Err(DbError::Sqlx(sqlx::Error::PoolClosed));
        }
        answer
            .await
            .unwrap_or(Err(DbError::Sqlx(sqlx::Error::PoolClosed)))
    }

    /// Takes no more requests; the thread finishes those it has and closes its connection.
    pub fn close(&self) {
        self.sender
            .lock()
            .unwrap_or_else(|poison| poison.into_inner())
            .take();
    }
}

/// The thread: a batch is every request waiting (up to [`MAX_BATCH`]) when the one before is
/// committed.
fn serve(
    connection: rusqlite::Connection,
    receiver: mpsc::Receiver<Box<dyn Request>>,
    gate: Arc<tokio::sync::Mutex<()>>,
    counters: &Counters,
) {
    while let Ok(first) = receiver.recv() {
        let mut batch = vec![first];
        batch.extend(receiver.try_iter().take(MAX_BATCH - 1));
        counters.batches.fetch_add(1, Ordering::Relaxed);
        counters
            .requests
            .fetch_add(batch.len() as u64, Ordering::Relaxed);
        let turn = gate.blocking_lock();
        match together(&connection, &mut batch) {
            Outcome::Committed => {}
            Outcome::Failed(error) => batch.iter_mut().for_each(|request| request.fail(&error)),
            Outcome::BodyFailed => {
                counters.replays.fetch_add(1, Ordering::Relaxed);
                for request in batch.iter_mut() {
                    alone(&connection, request.as_mut());
                }
            }
        }
        drop(turn);
        for request in batch {
            request.answer();
        }
    }
}

/// How a batch's one transaction ended.
enum Outcome {
    Committed,
    /// It could not begin or commit; nothing of it stands.
    Failed(rusqlite::Error),
    /// A body failed; nothing of the batch stands.
    BodyFailed,
}

/// The batch in one transaction.
fn together(connection: &rusqlite::Connection, batch: &mut [Box<dyn Request>]) -> Outcome {
    let outcome = (|| {
        statement(connection, "BEGIN IMMEDIATE")?;
        for request in batch.iter_mut() {
            if !request.run(connection) {
                return Ok(Outcome::BodyFailed);
            }
        }
        statement(connection, "COMMIT")?;
        Ok(Outcome::Committed)
    })();
    let outcome = outcome.unwrap_or_else(Outcome::Failed);
    if !matches!(outcome, Outcome::Committed) {
        roll_back(connection);
    }
    outcome
}

/// One request in a transaction of its own.
fn alone(connection: &rusqlite::Connection, request: &mut dyn Request) {
    if let Err(error) = statement(connection, "BEGIN IMMEDIATE") {
        return request.fail(&error);
    }
    if !request.run(connection) {
        return roll_back(connection);
    }
    if let Err(error) = statement(connection, "COMMIT") {
        request.fail(&error);
        roll_back(connection);
    }
}

/// A statement without parameters, prepared once.
fn statement(connection: &rusqlite::Connection, sql: &str) -> rusqlite::Result<()> {
    connection.prepare_cached(sql)?.execute([])?;
    Ok(())
}

/// Rolls back the open transaction, if any: the connection is ready for the next one.
fn roll_back(connection: &rusqlite::Connection) {
    if !connection.is_autocommit() {
        let _ = connection.execute_batch("ROLLBACK");
    }
}

/// The same error again, for each request of a batch that failed as a whole.
fn copy(error: &rusqlite::Error) -> rusqlite::Error {
    match error {
        rusqlite::Error::SqliteFailure(code, message) => {
            rusqlite::Error::SqliteFailure(*code, message.clone())
        }
        other => rusqlite::Error::SqliteFailure(
            rusqlite::ffi::Error::new(rusqlite::ffi::SQLITE_ERROR),
            Some(other.to_string()),
        ),
    }
}

/// An error of the coordinator's own (a panicking body): SQLite's `SQLITE_INTERNAL`, which
/// the API answers with 500 and logs.
fn internal(message: String) -> DbError {
    DbError::Sqlite(rusqlite::Error::SqliteFailure(
        rusqlite::ffi::Error::new(rusqlite::ffi::SQLITE_INTERNAL),
        Some(message),
    ))
}

/// Whether a writer error means the database is busy for now (another process holds the
/// write lock past the busy timeout): the API answers 503 and the worker retries.
pub fn is_busy(error: &rusqlite::Error) -> bool {
    matches!(
        error.sqlite_error_code(),
        Some(rusqlite::ErrorCode::DatabaseBusy | rusqlite::ErrorCode::DatabaseLocked)
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use rusqlite::params;

    fn insert_dataset(c: &rusqlite::Connection, name: &str) -> rusqlite::Result<()> {
        c.execute(
            "INSERT INTO datasets (name, registered_at_ms) VALUES (?1, 0)",
            params![name],
        )?;
        Ok(())
    }

    async fn datasets(pool: &crate::db::Pool) -> Vec<String> {
        sqlx::query_scalar("SELECT name FROM datasets ORDER BY name")
            .fetch_all(pool)
            .await
            .unwrap()
    }

    /// Requests queued behind the gate share one transaction; one that fails (an `Err` after
    /// it wrote, or a panic) is rolled back alone and answered with its error, and the others
    /// commit; every answer comes after its commit.
    #[tokio::test]
    async fn a_failing_request_is_rolled_back_alone_and_the_others_commit() {
        let (_folder, pool) = crate::db::open_temp().await;
        let before = pool.writer().unwrap().stats();
        let url = pool.writes().connect_options().database_url.to_string();
        let turn = super::super::gate(&url).lock_owned().await;
        let mut answers = Vec::new();
        for (index, fate) in ["commit", "err", "commit", "panic", "commit"]
            .iter()
            .enumerate()
        {
            let (pool, fate) = (pool.clone(), fate.to_string());
            answers.push(tokio::spawn(async move {
                let writer = pool.writer().unwrap();
                writer
                    .run(move |c| {
                        insert_dataset(c, &format!("d{index}"))?;
                        match fate.as_str() {
                            "err" => Err(DbError::Conflict(format!("d{index} refused"))),
                            "panic" => panic!("d{index} panicked"),
                            _ => Ok(index),
                        }
                    })
                    .await
            }));
        }
        // Every request is queued (the writer waits at the gate meanwhile).
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
        assert!(datasets(&pool).await.is_empty());
        drop(turn);
        let mut outcomes = Vec::new();
        for answer in answers {
            outcomes.push(answer.await.unwrap().map_err(|error| error.to_string()));
        }
        assert_eq!(outcomes[0], Ok(0));
        assert_eq!(outcomes[1], Err("conflict: d1 refused".into()));
        assert_eq!(outcomes[2], Ok(2));
        let panicked = outcomes[3].clone().unwrap_err();
        assert!(panicked.contains("d3 panicked"), "{panicked}");
        assert_eq!(outcomes[4], Ok(4));
        assert_eq!(datasets(&pool).await, ["d0", "d2", "d4"]);
        let stats = pool.writer().unwrap().stats();
        assert_eq!(stats.requests - before.requests, 5);
        // The first request may have been taken alone before the gate; the rest were one
        // batch, replayed once.
        assert!(stats.batches - before.batches <= 2, "{stats:?}");
        assert_eq!(stats.replays - before.replays, 1, "{stats:?}");
        // The connection is ready for more.
        let more = pool.writer().unwrap().run(|c| Ok(insert_dataset(c, "d5")?));
        more.await.unwrap();
        assert_eq!(datasets(&pool).await.len(), 4);
    }

    /// A batch whose requests all succeed is one commit, not one per request.
    #[tokio::test]
    async fn queued_requests_share_one_commit() {
        let (_folder, pool) = crate::db::open_temp().await;
        let url = pool.writes().connect_options().database_url.to_string();
        let writer = pool.writer().unwrap();
        // One request to start the thread's loop, then the gate held while 20 queue up.
        writer
            .run(|c| Ok(insert_dataset(c, "first")?))
            .await
            .unwrap();
        let before = writer.stats();
        let turn = super::super::gate(&url).lock_owned().await;
        let answers: Vec<_> = (0..20)
            .map(|index| {
                let pool = pool.clone();
                tokio::spawn(async move {
                    let writer = pool.writer().unwrap();
                    writer
                        .run(move |c| Ok(insert_dataset(c, &format!("q{index:02}"))?))
                        .await
                })
            })
            .collect();
        tokio::time::sleep(std::time::Duration::from_millis(200)).await;
        drop(turn);
        for answer in answers {
            answer.await.unwrap().unwrap();
        }
        let stats = writer.stats();
        assert_eq!(stats.requests - before.requests, 20);
        assert!(stats.batches - before.batches <= 2, "{stats:?}");
        assert_eq!(stats.replays, 0);
        assert_eq!(datasets(&pool).await.len(), 21);
    }

    /// After the pool closes, a write is refused as sqlx refuses one on a closed pool (the API
    /// answers 503), and the thread lets go of the file.
    #[tokio::test]
    async fn a_closed_writer_refuses_requests_as_a_closed_pool() {
        let (_folder, pool) = crate::db::open_temp().await;
        pool.close().await;
        let error = pool
            .writer()
            .unwrap()
            .run(|c| Ok(insert_dataset(c, "late")?))
            .await
            .unwrap_err();
        assert!(
            matches!(error, DbError::Sqlx(sqlx::Error::PoolClosed)),
            "{error}"
        );
    }
}
