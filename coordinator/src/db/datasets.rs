//! Registered datasets and their scenes.

use super::Tx;
use crate::db::Pool;
use nrgs_schemas::stage::Protocol;

/// Registers a dataset with its protocol (again: no change; the protocol stays the first).
pub async fn insert_dataset(
    tx: &mut Tx<'_>,
    name: &str,
    protocol: Protocol,
    now_ms: i64,
) -> Result<(), sqlx::Error> {
    sqlx::query(
        "INSERT INTO datasets (name, registered_at_ms, protocol) VALUES ($1, $2, $3) \
         ON CONFLICT DO NOTHING",
    )
    .bind(name)
    .bind(now_ms)
    .bind(protocol)
    .execute(&mut **tx)
    .await?;
    Ok(())
}

/// A registered dataset's protocol, `None` for an unknown dataset (on the pool or inside a
/// transaction).
pub async fn protocol<'e>(
    executor: impl sqlx::Executor<'e, Database = sqlx::Any>,
    name: &str,
) -> Result<Option<Protocol>, sqlx::Error> {
    sqlx::query_scalar("SELECT protocol FROM datasets WHERE name = $1")
        .bind(name)
        .fetch_optional(executor)
        .await
}

/// Adds a scene to a dataset (again: no change).
pub async fn insert_scene(tx: &mut Tx<'_>, dataset: &str, scene: &str) -> Result<(), sqlx::Error> {
    sqlx::query("INSERT INTO scenes (dataset, name) VALUES ($1, $2) ON CONFLICT DO NOTHING")
        .bind(dataset)
        .bind(scene)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

/// Whether a dataset is registered.
pub async fn exists(pool: &Pool, name: &str) -> Result<bool, sqlx::Error> {
    Ok(
        sqlx::query_scalar::<_, i64>("SELECT count(*) FROM datasets WHERE name = $1")
            .bind(name)
            .fetch_one(pool)
            .await?
            > 0,
    )
}

/// All dataset names.
pub async fn list(pool: &Pool) -> Result<Vec<String>, sqlx::Error> {
    sqlx::query_scalar("SELECT name FROM datasets ORDER BY name")
        .fetch_all(pool)
        .await
}

/// A dataset's scenes, by name.
pub async fn scenes(pool: &Pool, dataset: &str) -> Result<Vec<String>, sqlx::Error> {
    sqlx::query_scalar("SELECT name FROM scenes WHERE dataset = $1 ORDER BY name")
        .bind(dataset)
        .fetch_all(pool)
        .await
}
