//! Registered datasets and their scenes.

use super::Tx;
use sqlx::SqlitePool;

/// Registers a dataset (again: no change).
pub async fn insert_dataset(tx: &mut Tx<'_>, name: &str, now_ms: i64) -> Result<(), sqlx::Error> {
    sqlx::query("INSERT OR IGNORE INTO datasets (name, registered_at_ms) VALUES (?, ?)")
        .bind(name)
        .bind(now_ms)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

/// Adds a scene to a dataset (again: no change).
pub async fn insert_scene(tx: &mut Tx<'_>, dataset: &str, scene: &str) -> Result<(), sqlx::Error> {
    sqlx::query("INSERT OR IGNORE INTO scenes (dataset, name) VALUES (?, ?)")
        .bind(dataset)
        .bind(scene)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

/// Whether a dataset is registered.
pub async fn exists(pool: &SqlitePool, name: &str) -> Result<bool, sqlx::Error> {
    Ok(
        sqlx::query_scalar::<_, i64>("SELECT count(*) FROM datasets WHERE name = ?")
            .bind(name)
            .fetch_one(pool)
            .await?
            > 0,
    )
}

/// All dataset names.
pub async fn list(pool: &SqlitePool) -> Result<Vec<String>, sqlx::Error> {
    sqlx::query_scalar("SELECT name FROM datasets ORDER BY name")
        .fetch_all(pool)
        .await
}

/// A dataset's scenes, by name.
pub async fn scenes(pool: &SqlitePool, dataset: &str) -> Result<Vec<String>, sqlx::Error> {
    sqlx::query_scalar("SELECT name FROM scenes WHERE dataset = ? ORDER BY name")
        .bind(dataset)
        .fetch_all(pool)
        .await
}
