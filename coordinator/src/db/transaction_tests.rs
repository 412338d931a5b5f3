//! Opening and transactions: write transactions that read before they write must not fail
//! when another connection commits in between (SQLite's `SQLITE_BUSY_SNAPSHOT`, which the busy
//! timeout does not wait out for a deferred transaction); a server that cannot be reached is a
//! clear error.

use super::{begin_write, now_ms};
use std::time::Duration;

crate::db::conformance! {
async fn a_write_transaction_that_reads_first_waits_for_a_concurrent_writer_instead_of_failing(pool) {
    let mut tx = begin_write(&pool).await.unwrap();
    let before: i64 = sqlx::query_scalar("SELECT count(*) FROM datasets")
        .fetch_one(&mut **tx)
        .await
        .unwrap();
    assert_eq!(before, 0);
    // Another connection writes and commits while the transaction is open (as a worker's
    // registration did while the demo created its synthetic dataset). On SQLite the pool's
    // writes have one connection, so the other is a connection of its own, as another
    // process's would be.
    let other = {
        let url = pool.connect_options().database_url.to_string();
        tokio::spawn(async move {
            let other = sqlx::AnyPool::connect(&url).await?;
            sqlx::query(
                "INSERT INTO workers (id, name, threads, stages_json, registered_at_ms, last_seen_at_ms)
                 VALUES ('w', 'w', 1, '[]', 0, 0)",
            )
            .execute(&other)
            .await
        })
    };
    tokio::time::sleep(Duration::from_millis(100)).await;
    sqlx::query("INSERT INTO datasets (name, registered_at_ms) VALUES ('d', $1)")
        .bind(now_ms())
        .execute(&mut **tx)
        .await
        .expect("the transaction's write after its read");
    tx.commit().await.unwrap();
    other.await.unwrap().expect("the other connection's write, after the commit");
    let workers: i64 = sqlx::query_scalar("SELECT count(*) FROM workers")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(workers, 1);
}
}

/// This process's SQLite writers take turns at the write gate: a second write transaction
/// starts only when the first has committed (instead of retrying in SQLite's busy handler,
/// which sleeps up to 100 ms per try), and a single-statement write waits its turn as well.
#[tokio::test]
async fn sqlite_writers_take_turns_at_the_gate() {
    let (_folder, pool) = super::open_temp().await;
    let first = begin_write(&pool).await.unwrap();
    let second = {
        let pool = pool.clone();
        tokio::spawn(async move {
            let mut tx = begin_write(&pool).await.unwrap();
            sqlx::query("INSERT INTO datasets (name, registered_at_ms) VALUES ('second', 0)")
                .execute(&mut **tx)
                .await
                .unwrap();
            tx.commit().await.unwrap();
        })
    };
    let worker = crate::db::workers::WorkerRow {
        id: "w".into(),
        name: "w".into(),
        threads: 1,
        stages_json: "[]".into(),
        registered_at_ms: 0,
        last_seen_at_ms: 0,
        left_at_ms: None,
    };
    let single = {
        let pool = pool.clone();
        tokio::spawn(async move { crate::db::workers::insert(&pool, &worker).await })
    };
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(
        !second.is_finished(),
        "the second transaction waits for the first"
    );
    assert!(
        !single.is_finished(),
        "a single write waits for the open transaction"
    );
    first.commit().await.unwrap();
    tokio::time::timeout(Duration::from_secs(10), second)
        .await
        .expect("the second transaction runs once the first committed")
        .unwrap();
    tokio::time::timeout(Duration::from_secs(10), single)
        .await
        .expect("the single write runs")
        .unwrap()
        .unwrap();
    let datasets: i64 = sqlx::query_scalar("SELECT count(*) FROM datasets")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(datasets, 1);
    // An in-memory database has one connection, which is its own gate.
    let memory = super::open("sqlite::memory:").await.unwrap();
    assert!(super::write_gate(&memory).await.is_none());
}

/// A PostgreSQL server that cannot be reached is an error naming the URL (its password
/// hidden), not a panic.
#[tokio::test]
async fn an_unreachable_postgres_server_is_an_error_naming_its_url() {
    // Port 1 on loopback: nothing listens there, the connection is refused at once.
    let url = "postgres://nrgs:secret-password@127.0.0.1:1/nrgs";
    let error = super::open(url).await.unwrap_err().to_string();
    assert!(
        error.contains("cannot open the database postgres://nrgs:***@127.0.0.1:1/nrgs"),
        "{error}"
    );
    assert!(!error.contains("secret-password"), "{error}");
}

/// On a SQLite file, writes have one connection of their own and the read connections are
/// `query_only`: a write sent to the read pool fails at once, naming the read-only database,
/// instead of waiting for the write lock; what the write connection committed is what the
/// next read sees.
#[tokio::test]
async fn sqlite_reads_are_query_only_and_see_each_committed_write() {
    let (_folder, pool) = super::open_temp().await;
    assert_eq!(pool.writes().options().get_max_connections(), 1);
    assert_eq!(
        pool.options().get_max_connections(),
        super::SQLITE_READ_CONNECTIONS
    );
    let started = std::time::Instant::now();
    let error = sqlx::query("INSERT INTO datasets (name, registered_at_ms) VALUES ('d', 0)")
        .execute(&pool)
        .await
        .unwrap_err()
        .to_string();
    assert!(error.contains("readonly database"), "{error}");
    assert!(
        started.elapsed() < Duration::from_secs(1),
        "refused at once"
    );
    for n in 0..20 {
        let mut tx = begin_write(&pool).await.unwrap();
        sqlx::query("INSERT INTO datasets (name, registered_at_ms) VALUES ($1, 0)")
            .bind(format!("d{n}"))
            .execute(&mut **tx)
            .await
            .unwrap();
        tx.commit().await.unwrap();
        let seen: i64 = sqlx::query_scalar("SELECT count(*) FROM datasets")
            .fetch_one(&pool)
            .await
            .unwrap();
        assert_eq!(seen, n + 1, "the read after commit {n}");
    }
}
