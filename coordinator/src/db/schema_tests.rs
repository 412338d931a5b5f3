//! The SQLite and PostgreSQL migrations describe the same tables, columns (name, type, NOT
//! NULL, primary key) and indexes (name, table, key columns, partial condition), read back from
//! the live databases. PostgreSQL's explicit `rowid` identity columns stand for SQLite's
//! implicit rowid and are left out.

use super::{Pool, open_temp, open_temp_postgres};
use std::collections::BTreeSet;

/// `table.column type [not null] [pk]` lines.
type Columns = BTreeSet<String>;
/// `index on table (keys) [where …]` lines.
type Indexes = BTreeSet<String>;

fn sqlite_type(declared: &str) -> &'static str {
    match declared {
        "INTEGER" => "integer",
        "REAL" => "real",
        "TEXT" => "text",
        other => panic!("a SQLite column type the check does not know: {other}"),
    }
}

fn postgres_type(declared: &str) -> &'static str {
    match declared {
        "bigint" => "integer",
        "double precision" => "real",
        "text" => "text",
        other => panic!("a PostgreSQL column type with no SQLite counterpart: {other}"),
    }
}

/// The part of a `CREATE INDEX` after `ON`: the key list and any `WHERE`, without the
/// parentheses, spaces and case either engine adds.
fn index_shape(table: &str, definition: &str) -> String {
    let keys = &definition[definition.find('(').expect("an index with a key list")..];
    let normal: String = keys
        .chars()
        .filter(|c| !matches!(c, '(' | ')' | ' '))
        .collect::<String>()
        .to_lowercase();
    format!("on {table} {normal}")
}

async fn sqlite_schema(pool: &Pool) -> (Columns, Indexes) {
    let tables: Vec<String> = sqlx::query_scalar(
        "SELECT name FROM sqlite_master WHERE type = 'table' AND name NOT LIKE 'sqlite_%' \
         AND name != '_sqlx_migrations'",
    )
    .fetch_all(pool)
    .await
    .unwrap();
    let mut columns = Columns::new();
    for table in &tables {
        let rows: Vec<(String, String, i64, i64)> =
            sqlx::query_as("SELECT name, type, \"notnull\", pk FROM pragma_table_info($1)")
                .bind(table)
                .fetch_all(pool)
                .await
                .unwrap();
        for (name, declared, not_null, pk) in rows {
            // SQLite lets a primary key column be NULL unless it says NOT NULL; PostgreSQL's
            // primary keys are NOT NULL always, and so are the coordinator's ids in practice.
            let not_null = not_null != 0 || pk != 0;
            columns.insert(format!(
                "{table}.{name} {}{}{}",
                sqlite_type(&declared),
                if not_null { " not null" } else { "" },
                if pk != 0 { " pk" } else { "" }
            ));
        }
    }
    let indexes: Vec<(String, String, String)> = sqlx::query_as(
        "SELECT name, tbl_name, sql FROM sqlite_master WHERE type = 'index' AND sql IS NOT NULL",
    )
    .fetch_all(pool)
    .await
    .unwrap();
    let indexes = indexes
        .into_iter()
        .map(|(name, table, sql)| format!("{name} {}", index_shape(&table, &sql)))
        .collect();
    (columns, indexes)
}

async fn postgres_schema(pool: &Pool) -> (Columns, Indexes) {
    let rows: Vec<(String, String, String, String, i64)> = sqlx::query_as(
        "SELECT c.table_name::text, c.column_name::text, c.data_type::text, c.is_nullable::text, \
           CASE WHEN EXISTS (SELECT 1 FROM information_schema.key_column_usage k \
             JOIN information_schema.table_constraints t \
               ON t.constraint_name = k.constraint_name AND t.table_name = k.table_name \
             WHERE t.constraint_type = 'PRIMARY KEY' AND k.table_name = c.table_name \
               AND k.column_name = c.column_name) THEN 1 ELSE 0 END \
         FROM information_schema.columns c \
         WHERE c.table_schema = 'public' AND c.table_name != '_sqlx_migrations' \
           AND c.column_name != 'rowid'",
    )
    .fetch_all(pool)
    .await
    .unwrap();
    let columns = rows
        .into_iter()
        .map(|(table, name, declared, nullable, pk)| {
            format!(
                "{table}.{name} {}{}{}",
                postgres_type(&declared),
                if nullable == "NO" { " not null" } else { "" },
                if pk != 0 { " pk" } else { "" }
            )
        })
        .collect();
    // Indexes of constraints (primary keys, UNIQUE) are implicit on SQLite too.
    let indexes: Vec<(String, String, String)> = sqlx::query_as(
        "SELECT i.indexname::text, i.tablename::text, i.indexdef FROM pg_indexes i \
         WHERE i.schemaname = 'public' AND i.tablename != '_sqlx_migrations' \
           AND NOT EXISTS (SELECT 1 FROM pg_constraint c WHERE c.conname = i.indexname)",
    )
    .fetch_all(pool)
    .await
    .unwrap();
    let indexes = indexes
        .into_iter()
        .map(|(name, table, definition)| {
            let definition = definition.replace(" USING btree", "");
            format!("{name} {}", index_shape(&table, &definition))
        })
        .collect();
    (columns, indexes)
}

#[tokio::test]
async fn the_sqlite_and_postgres_migrations_describe_the_same_tables_and_indexes() {
    let Some(postgres) = open_temp_postgres().await else {
        eprintln!("skipped: NRGS_TEST_POSTGRES_URL is not set");
        return;
    };
    let (_folder, sqlite) = open_temp().await;
    let (sqlite_columns, sqlite_indexes) = sqlite_schema(&sqlite).await;
    let (postgres_columns, postgres_indexes) = postgres_schema(&postgres).await;
    assert!(sqlite_columns.len() > 60, "{sqlite_columns:?}");
    assert!(sqlite_indexes.len() > 10, "{sqlite_indexes:?}");
    let only = |a: &BTreeSet<String>, b: &BTreeSet<String>| -> Vec<String> {
        a.difference(b).cloned().collect()
    };
    assert_eq!(
        (
            only(&sqlite_columns, &postgres_columns),
            only(&postgres_columns, &sqlite_columns)
        ),
        (vec![], vec![]),
        "columns only on SQLite, only on PostgreSQL"
    );
    assert_eq!(
        (
            only(&sqlite_indexes, &postgres_indexes),
            only(&postgres_indexes, &sqlite_indexes)
        ),
        (vec![], vec![]),
        "indexes only on SQLite, only on PostgreSQL"
    );
}
