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
        .fetch_one(&mut *tx)
        .await
        .unwrap();
    assert_eq!(before, 0);
    // Another connection writes and commits while the transaction is open (as a worker's
    // registration did while the demo created its synthetic dataset).
    let other = {
        let pool = pool.clone();
        tokio::spawn(async move {
            sqlx::query(
                "INSERT INTO workers (id, name, threads, stages_json, registered_at_ms, last_seen_at_ms)
                 VALUES ('w', 'w', 1, '[]', 0, 0)",
            )
            .execute(&pool)
            .await
        })
    };
    tokio::time::sleep(Duration::from_millis(100)).await;
    sqlx::query("INSERT INTO datasets (name, registered_at_ms) VALUES ('d', $1)")
        .bind(now_ms())
        .execute(&mut *tx)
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
