//! The worker's REST client of the coordinator: register, lease (long poll), heartbeat,
//! complete, fail, release. Every call carries the bearer token.

use nrgs_schemas::api::{
    Completion, ErrorBody, Failure, Heartbeat, HeartbeatResponse, Lease, LeaseRequest,
    LeaseResponse, RegisterWorker, Release, WorkerInfo,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::time::Duration;

/// Why a call to the coordinator failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// 409: the lease was lost (expired and given to another worker, or the job was finished).
    #[error("lease lost: {0}")]
    Conflict(String),
    /// Any other non-success answer.
    #[error("coordinator answered {status}: {message}")]
    Refused { status: u16, message: String },
    /// The coordinator could not be reached (it may be restarting): worth retrying.
    #[error("coordinator unreachable: {0}")]
    Transport(#[from] reqwest::Error),
}

impl ClientError {
    /// Whether trying again later can help.
    pub fn is_retryable(&self) -> bool {
        match self {
            ClientError::Transport(_) => true,
            ClientError::Refused { status, .. } => *status >= 500,
            ClientError::Conflict(_) => false,
        }
    }
}

/// A client of one coordinator.
#[derive(Debug, Clone)]
pub struct CoordinatorClient {
    http: reqwest::Client,
    base_url: String,
    token: String,
}

impl CoordinatorClient {
    /// A client of the coordinator at `base_url` (e.g. `http://127.0.0.1:8080`).
    pub fn new(base_url: &str, token: &str) -> Result<CoordinatorClient, ClientError> {
        let http = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(5))
            .build()?;
        Ok(CoordinatorClient {
            http,
            base_url: base_url.trim_end_matches('/').to_string(),
            token: token.to_string(),
        })
    }

    async fn post<B: Serialize, T: DeserializeOwned>(
        &self,
        path: &str,
        body: &B,
        timeout: Duration,
    ) -> Result<Option<T>, ClientError> {
        let response = self
            .http
            .post(format!("{}{path}", self.base_url))
            .bearer_auth(&self.token)
            .timeout(timeout)
            .json(body)
            .send()
            .await?;
        let status = response.status();
        if status == reqwest::StatusCode::NO_CONTENT {
            return Ok(None);
        }
        let bytes = response.bytes().await?;
        if status.is_success() {
            return serde_json::from_slice(&bytes)
                .map(Some)
                .map_err(|e| ClientError::Refused {
                    status: status.as_u16(),
                    message: format!("unreadable answer: {e}"),
                });
        }
        let message = serde_json::from_slice::<ErrorBody>(&bytes)
            .map(|body| body.message)
            .unwrap_or_else(|_| String::from_utf8_lossy(&bytes).into_owned());
        if status == reqwest::StatusCode::CONFLICT {
            Err(ClientError::Conflict(message))
        } else {
            Err(ClientError::Refused {
                status: status.as_u16(),
                message,
            })
        }
    }

    fn required<T>(answer: Option<T>) -> Result<T, ClientError> {
        answer.ok_or_else(|| ClientError::Refused {
            status: 204,
            message: "expected a body".into(),
        })
    }

    /// Registers this worker.
    pub async fn register(&self, body: &RegisterWorker) -> Result<WorkerInfo, ClientError> {
        Self::required(
            self.post("/api/workers", body, Duration::from_secs(10))
                .await?,
        )
    }

    /// Asks for a job, waiting up to `wait_ms` on the coordinator's side.
    pub async fn lease(&self, worker_id: &str, wait_ms: u64) -> Result<Option<Lease>, ClientError> {
        let body = LeaseRequest {
            worker_id: worker_id.to_string(),
            wait_ms,
        };
        let timeout = Duration::from_millis(wait_ms) + Duration::from_secs(10);
        let answer: LeaseResponse =
            Self::required(self.post("/api/leases", &body, timeout).await?)?;
        Ok(answer.lease)
    }

    /// Extends the lease of a job.
    pub async fn heartbeat(
        &self,
        job_id: &str,
        beat: &Heartbeat,
    ) -> Result<HeartbeatResponse, ClientError> {
        Self::required(
            self.post(
                &format!("/api/jobs/{job_id}/heartbeat"),
                beat,
                Duration::from_secs(10),
            )
            .await?,
        )
    }

    /// Completes a job.
    pub async fn complete(&self, job_id: &str, completion: &Completion) -> Result<(), ClientError> {
        self.post::<_, serde_json::Value>(
            &format!("/api/jobs/{job_id}/complete"),
            completion,
            Duration::from_secs(30),
        )
        .await
        .map(|_| ())
    }

    /// Reports a failed attempt.
    pub async fn fail(&self, job_id: &str, failure: &Failure) -> Result<(), ClientError> {
        self.post::<_, serde_json::Value>(
            &format!("/api/jobs/{job_id}/fail"),
            failure,
            Duration::from_secs(10),
        )
        .await
        .map(|_| ())
    }

    /// Gives a job back unfinished.
    pub async fn release(&self, job_id: &str, release: &Release) -> Result<(), ClientError> {
        self.post::<_, serde_json::Value>(
            &format!("/api/jobs/{job_id}/release"),
            release,
            Duration::from_secs(10),
        )
        .await
        .map(|_| ())
    }
}
