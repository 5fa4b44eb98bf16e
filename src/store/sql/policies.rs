//! Published policy versions and the names pointing at them.
use super::statements;
use super::{not_found, Column, Dialect, SqlStore};
use crate::store::backend::PolicyStore;
use crate::store::error::StoreError;
use crate::store::types::*;
use async_trait::async_trait;
use sqlx::{ColumnIndex, Encode, Executor, Row, Type};

#[async_trait]
impl<DB> PolicyStore for SqlStore<DB>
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
    async fn publish_policy(&self, policy: NewPolicy) -> Result<PolicyVersionInfo, StoreError> {
        let mut tx = self.begin_write().await?;
        let v = Self::publish_in(&mut tx, &policy, self.now()).await?;
        tx.commit().await?;
        Ok(v)
    }

    async fn list_policies(&self) -> Result<Vec<PolicyVersionInfo>, StoreError> {
        let rows = sqlx::query(statements::LIST_CURRENT)
            .fetch_all(&self.pool)
            .await?;
        rows.iter().map(Self::read_version).collect()
    }

    async fn get_policy(
        &self,
        name: &str,
        version: Option<PolicyVersion>,
    ) -> Result<PolicyVersionInfo, StoreError> {
        let row = match version {
            None => {
                sqlx::query(statements::GET_CURRENT)
                    .bind(name)
                    .fetch_optional(&self.pool)
                    .await?
            }
            Some(v) => {
                sqlx::query(statements::GET_VERSION)
                    .bind(name)
                    .bind(i64::from(v))
                    .fetch_optional(&self.pool)
                    .await?
            }
        };
        let row = row.ok_or_else(|| match version {
            None => not_found("policy", name),
            Some(v) => not_found("policy version", format!("{name}@{v}")),
        })?;
        Self::read_version(&row)
    }

    async fn list_policy_versions(&self, name: &str) -> Result<Vec<PolicyVersionInfo>, StoreError> {
        let rows = sqlx::query(statements::LIST_VERSIONS)
            .bind(name)
            .fetch_all(&self.pool)
            .await?;
        if rows.is_empty() {
            return Err(not_found("policy", name));
        }
        rows.iter().map(Self::read_version).collect()
    }

    async fn load_policy_blob(
        &self,
        name: &str,
        version: PolicyVersion,
    ) -> Result<Vec<u8>, StoreError> {
        let row = sqlx::query(statements::LOAD_BLOB)
            .bind(name)
            .bind(i64::from(version))
            .fetch_optional(&self.pool)
            .await?
            .ok_or_else(|| not_found("policy version", format!("{name}@{version}")))?;
        Ok(row.try_get("blob")?)
    }

    async fn current_versions(&self) -> Result<Vec<(String, PolicyVersion)>, StoreError> {
        let rows = sqlx::query(statements::CURRENT_VERSIONS)
            .fetch_all(&self.pool)
            .await?;
        rows.iter()
            .map(|r| {
                let v: i64 = r.try_get("current_version")?;
                let v = PolicyVersion::try_from(v)
                    .map_err(|e| StoreError::corrupt("policy version", e))?;
                Ok((r.try_get("name")?, v))
            })
            .collect()
    }
}
