//! Stored moment fields.
use super::statements;
use super::{not_found, Column, Dialect, SqlStore};
use crate::store::backend::MomentFieldStore;
use crate::store::error::StoreError;
use crate::store::types::*;
use async_trait::async_trait;
use sqlx::{ColumnIndex, Encode, Executor, Type};
use uuid::Uuid;

#[async_trait]
impl<DB> MomentFieldStore for SqlStore<DB>
where
    DB: Dialect,
    for<'c> &'c mut DB::Connection: Executor<'c, Database = DB>,
    for<'a> &'a str: ColumnIndex<DB::Row> + Encode<'a, DB> + Type<DB>,
    String: Column<DB>,
    i64: Column<DB>,
    f64: Column<DB>,
    bool: Column<DB>,
    Vec<u8>: Column<DB>,
    Option<String>: Column<DB>,
    Option<f64>: Column<DB>,
    Option<Vec<u8>>: Column<DB>,
{
    async fn put_moment_field(&self, field: NewMomentField) -> Result<Uuid, StoreError> {
        let mut tx = self.begin_write().await?;
        let id = Self::insert_field_in(&mut tx, &field, self.now()).await?;
        tx.commit().await?;
        Ok(id)
    }

    async fn get_moment_field(&self, id: Uuid) -> Result<StoredMomentField, StoreError> {
        let row = sqlx::query(statements::GET_FIELD)
            .bind(id.to_string())
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| not_found("moment field", id))?;
        Self::read_field(&row)
    }
}
