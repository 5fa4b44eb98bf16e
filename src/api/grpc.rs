//! The gRPC `causalnav.v1.Planner` service (docs/design.md §5.2): a thin translation onto [`Service`].
use std::pin::Pin;
use std::sync::Arc;
use std::time::Instant;

use futures::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use super::auth::{require_granted, Scope};
use super::error::ApiError;
use crate::proto::planner_server::Planner;
use crate::proto::{
    ActionBatch, ActionBatchReply, ActionError, ActionReply, ActionRequest, PolicyInfo,
    PolicyRequest,
};
use crate::service::{ActionOutcome, PolicyRef, ServedPolicy, Service, ServiceError};

/// Batches up to this many states are answered on the async worker; larger ones go to the
/// blocking pool so that one big batch cannot stall other connections.
const INLINE_BATCH: usize = 32;

/// The `Planner` implementation.
#[derive(Clone)]
pub struct PlannerService {
    service: Service,
}

impl PlannerService {
    /// The gRPC service answering from `service`.
    pub fn new(service: Service) -> Self {
        Self { service }
    }
}

fn reply(outcome: ActionOutcome, request_id: String) -> ActionReply {
    ActionReply {
        action: outcome.action as u32,
        action_name: outcome.action_name,
        action_params: outcome.action_params,
        value: outcome.value,
        q_values: outcome.q_values.iter().map(|q| q.unwrap_or(0.0)).collect(),
        q_defined: outcome.q_values.iter().map(Option::is_some).collect(),
        out_of_support: outcome.out_of_support,
        policy_version: outcome.policy_version.into(),
        request_id,
        error: None,
    }
}

/// The reply to a streamed message that could not be answered: the error the unary call would
/// have returned, in the message, so that the stream goes on.
fn error_reply(e: ApiError, request_id: String) -> ActionReply {
    e.log_if_internal("stream message failed");
    ActionReply {
        request_id,
        error: Some(ActionError {
            code: e.grpc_code() as i32,
            reason: e.code().into(),
            message: e.public_message(),
        }),
        ..ActionReply::default()
    }
}

/// Answer one request from an already resolved policy.
fn answer_one(policy: &ServedPolicy, req: ActionRequest) -> Result<ActionReply, ServiceError> {
    let out = policy.answer(&req.state, &req.feature)?;
    Ok(reply(out, req.request_id))
}

/// Answer a batch from one resolved policy, in request order.
fn answer_batch(
    policy: &ServedPolicy,
    requests: Vec<ActionRequest>,
) -> Result<Vec<ActionReply>, ApiError> {
    requests
        .into_iter()
        .enumerate()
        .map(|(i, r)| {
            answer_one(policy, r).map_err(|e| match ApiError::from(e) {
                ApiError::InvalidQuery { reason } => ApiError::InvalidQuery {
                    reason: format!("requests[{i}]: {reason}"),
                },
                other => other,
            })
        })
        .collect()
}

/// The `PolicyInfo` message of a served policy.
pub fn policy_info(p: &ServedPolicy) -> PolicyInfo {
    let m = &p.meta;
    PolicyInfo {
        name: m.name.clone(),
        version: m.version.into(),
        dataset_id: m.dataset_id.clone(),
        job_id: m.job_id.clone(),
        supporting_states: u32::try_from(p.model.len()).unwrap_or(u32::MAX),
        action_names: m.actions.iter().map(|a| a.name.clone()).collect(),
        state_names: m.state_names.clone(),
        feature_names: m.feature_names.clone(),
        settings_json: m.settings.to_string(),
        created_at: m.created_at.clone(),
    }
}

type ReplyStream = Pin<Box<dyn Stream<Item = Result<ActionReply, Status>> + Send + 'static>>;

#[tonic::async_trait]
impl Planner for PlannerService {
    async fn get_action(
        &self,
        request: Request<ActionRequest>,
    ) -> Result<Response<ActionReply>, Status> {
        let req = request.into_inner();
        let policy = self
            .service
            .resolve(&PolicyRef::parse(&req.policy, "policy")?)
            .await?;
        let reply = answer_one(&policy, req)?;
        self.service
            .metrics()
            .actions_answered
            .with_label_values(&["grpc"])
            .inc();
        Ok(Response::new(reply))
    }

    async fn get_actions(
        &self,
        request: Request<ActionBatch>,
    ) -> Result<Response<ActionBatchReply>, Status> {
        let batch = request.into_inner();
        let limit = self.service.limits().max_batch;
        if batch.requests.len() > limit {
            return Err(ApiError::TooManyItems {
                field: "requests",
                got: batch.requests.len(),
                limit,
            }
            .into());
        }
        // One resolution for the whole batch: every reply names the same version. A request
        // naming another policy would otherwise be answered from the batch's without a word.
        if let Some((i, r)) = batch
            .requests
            .iter()
            .enumerate()
            .find(|(_, r)| !r.policy.is_empty() && r.policy != batch.policy)
        {
            return Err(ApiError::BadRequest {
                field: format!("requests[{i}].policy"),
                reason: format!(
                    "`{}` differs from the batch's `{}`; a batch answers from one policy (leave it empty or the same)",
                    r.policy, batch.policy
                ),
            }
            .into());
        }
        let policy = self
            .service
            .resolve(&PolicyRef::parse(&batch.policy, "policy")?)
            .await?;
        let version = policy.meta.version;
        let n = batch.requests.len() as u64;
        let replies = if batch.requests.len() <= INLINE_BATCH {
            answer_batch(&policy, batch.requests)?
        } else {
            let requests = batch.requests;
            tokio::task::spawn_blocking(move || answer_batch(&policy, requests))
                .await
                .map_err(|e| ApiError::Internal {
                    reason: format!("batch worker: {e}"),
                })??
        };
        self.service
            .metrics()
            .actions_answered
            .with_label_values(&["grpc"])
            .inc_by(n);
        Ok(Response::new(ActionBatchReply {
            replies,
            policy_version: version.into(),
        }))
    }

    type StreamActionsStream = ReplyStream;

    async fn stream_actions(
        &self,
        request: Request<Streaming<ActionRequest>>,
    ) -> Result<Response<Self::StreamActionsStream>, Status> {
        let inbound = request.into_inner();
        let service = self.service.clone();
        let latency = service
            .metrics()
            .stream_message_latency
            .with_label_values(&["StreamActions"]);
        let answered = service
            .metrics()
            .actions_answered
            .with_label_values(&["grpc"]);
        // The stream ends cleanly when the server starts shutting down, so a long-lived robot
        // stream cannot hold graceful shutdown open.
        let shutdown = service.shutdown_token().clone().cancelled_owned();
        let out = inbound.take_until(shutdown).then(move |msg| {
            let service = service.clone();
            let latency = latency.clone();
            let answered = answered.clone();
            async move {
                // A broken transport ends the stream; a message that cannot be answered gets
                // its error in its reply and the stream goes on.
                let req = msg?;
                let start = Instant::now();
                let request_id = req.request_id.clone();
                // Resolved per message: a new version takes effect at the next message,
                // never inside one.
                let answered_here = async {
                    let policy: Arc<ServedPolicy> = service
                        .resolve(&PolicyRef::parse(&req.policy, "policy")?)
                        .await?;
                    answer_one(&policy, req)
                };
                match answered_here.await {
                    Ok(reply) => {
                        latency.observe(start.elapsed().as_secs_f64());
                        answered.inc();
                        Ok(reply)
                    }
                    Err(e) => Ok(error_reply(ApiError::from(e), request_id)),
                }
            }
        });
        Ok(Response::new(Box::pin(out)))
    }

    async fn get_policy(
        &self,
        request: Request<PolicyRequest>,
    ) -> Result<Response<PolicyInfo>, Status> {
        // Policy details (settings, provenance) are admin data (§5.3), like `GET /policies/{name}`;
        // robots need only the version, which every action reply names.
        require_granted(&request, Scope::Admin)?;
        let req = request.into_inner();
        let policy = self
            .service
            .resolve(&PolicyRef::parse(&req.policy, "policy")?)
            .await?;
        Ok(Response::new(policy_info(&policy)))
    }
}
