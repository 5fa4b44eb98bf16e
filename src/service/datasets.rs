//! Dataset use-cases: create from a schema, list, show, and stream an upload into one.
use bytes::Bytes;
use futures::Stream;
use uuid::Uuid;

use super::{Service, ServiceError};
use crate::ingest::{self, IngestReport};
use crate::store::{DatasetInfo, MapRef};
use causalnav_core::estimate::Schema;

impl Service {
    /// Create an empty dataset after checking its name and schema (docs/design.md §2).
    pub async fn create_dataset(
        &self,
        name: &str,
        schema: &Schema,
    ) -> Result<DatasetInfo, ServiceError> {
        if name.trim().is_empty() {
            return Err(ServiceError::invalid("name", "must not be empty"));
        }
        schema.validate()?;
        // A schema that derives features from a map pins the map's version now, so that later
        // uploads of the map never change what this dataset's rows mean (docs/design.md §2.2).
        let mut schema = schema.clone();
        if let Some(text) = &schema.map {
            let r = MapRef::parse(text).map_err(|e| ServiceError::invalid("map", e))?;
            let info = self.inner.store.get_map(&r.name, r.version).await?;
            schema.map = Some(format!("{}@{}", info.name, info.version));
        }
        Ok(self.inner.store.create_dataset(name, &schema).await?)
    }

    /// Every dataset.
    pub async fn list_datasets(&self) -> Result<Vec<DatasetInfo>, ServiceError> {
        Ok(self.inner.store.list_datasets().await?)
    }

    /// One dataset: counts per action, bounds and size.
    pub async fn dataset(&self, id: Uuid) -> Result<DatasetInfo, ServiceError> {
        Ok(self.inner.store.get_dataset(id).await?)
    }

    /// Stream an upload into `dataset` atomically, within the configured size limit
    /// (docs/design.md §5.1; the loop is `ingest::ingest`).
    pub async fn upload<S, E>(
        &self,
        dataset: Uuid,
        content_type: Option<&str>,
        query: Option<&str>,
        body: S,
        idempotency_key: Option<&str>,
    ) -> Result<IngestReport, ServiceError>
    where
        S: Stream<Item = Result<Bytes, E>> + Send,
        E: std::fmt::Display,
    {
        Ok(ingest::ingest_with_query(
            self.inner.store.as_ref(),
            dataset,
            content_type,
            query,
            body,
            idempotency_key,
            self.inner.limits.max_upload_bytes,
        )
        .await?)
    }
}
