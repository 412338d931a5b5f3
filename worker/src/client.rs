//! The worker's REST client of the coordinator: register, lease (long poll), heartbeat,
//! complete, fail, release. Every call carries the bearer token. Several coordinators of one
//! PostgreSQL database may be given (`http://a:8080,http://b:8080`): calls go to one of them,
//! and a call that cannot reach it moves the client on to the next (the caller's retry then
//! goes there). Worker ids, leases and tokens live in the shared database, so any coordinator
//! answers for them.

use nrgs_schemas::api::{
    Completion, ErrorBody, Failure, Heartbeat, HeartbeatResponse, Lease, LeaseRequest,
    LeaseResponse, RegisterWorker, Release, WorkerInfo,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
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

/// A client of one coordinator, or of several that share a database.
#[derive(Debug, Clone)]
pub struct CoordinatorClient {
    http: reqwest::Client,
    base_urls: Arc<Vec<String>>,
    /// The index of the coordinator calls go to now (shared by the clones: the heartbeat
    /// task's failover moves the main loop too).
    current: Arc<AtomicUsize>,
    token: String,
}

impl CoordinatorClient {
    /// A client of the coordinator at `base_url` (e.g. `http://127.0.0.1:8080`), or of the
    /// comma-separated coordinators it lists.
    pub fn new(base_url: &str, token: &str) -> Result<CoordinatorClient, ClientError> {
        let http = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(5))
            .build()?;
        let base_urls: Vec<String> = base_url
            .split(',')
            .map(|url| url.trim().trim_end_matches('/').to_string())
            .filter(|url| !url.is_empty())
            .collect();
        if base_urls.is_empty() {
            return Err(ClientError::Refused {
                status: 0,
                message: format!("no coordinator URL in {base_url:?}"),
            });
        }
        Ok(CoordinatorClient {
            http,
            base_urls: Arc::new(base_urls),
            current: Arc::new(AtomicUsize::new(0)),
            token: token.to_string(),
        })
    }

    /// The coordinator calls go to now.
    pub fn base_url(&self) -> &str {
        &self.base_urls[self.current.load(Ordering::Relaxed) % self.base_urls.len()]
    }

    /// After a call to `failed` could not reach it: the next coordinator, unless another
    /// task moved on already.
    fn fail_over(&self, failed: usize) {
        if self.base_urls.len() > 1
            && self
                .current
                .compare_exchange(
                    failed,
                    (failed + 1) % self.base_urls.len(),
                    Ordering::Relaxed,
                    Ordering::Relaxed,
                )
                .is_ok()
        {
            tracing::warn!(
                from = %self.base_urls[failed],
                to = %self.base_urls[(failed + 1) % self.base_urls.len()],
                "coordinator unreachable: failing over"
            );
        }
    }

    async fn post<B: Serialize, T: DeserializeOwned>(
        &self,
        path: &str,
        body: &B,
        timeout: Duration,
    ) -> Result<Option<T>, ClientError> {
        self.call(reqwest::Method::POST, path, Some(body), timeout)
            .await
    }

    async fn call<B: Serialize, T: DeserializeOwned>(
        &self,
        method: reqwest::Method,
        path: &str,
        body: Option<&B>,
        timeout: Duration,
    ) -> Result<Option<T>, ClientError> {
        let index = self.current.load(Ordering::Relaxed) % self.base_urls.len();
        let mut request = self
            .http
            .request(method, format!("{}{path}", self.base_urls[index]))
            .bearer_auth(&self.token)
            .timeout(timeout);
        if let Some(body) = body {
            request = request.json(body);
        }
        let sent = request.send().await;
        let response = match sent {
            Ok(response) => response,
            Err(error) => {
                // A refused or broken connection: that coordinator is down (a timeout of a
                // long poll is not a reason to leave a live one, but is one to try another).
                if error.is_connect() || error.is_request() || error.is_timeout() {
                    self.fail_over(index);
                }
                return Err(error.into());
            }
        };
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

    /// Registers a dataset and its scenes (`POST /api/datasets`).
    pub async fn register_dataset(
        &self,
        body: &nrgs_schemas::api::RegisterDataset,
    ) -> Result<nrgs_schemas::api::DatasetInfo, ClientError> {
        Self::required(
            self.post("/api/datasets", body, Duration::from_secs(30))
                .await?,
        )
    }

    /// Registers this worker.
    pub async fn register(&self, body: &RegisterWorker) -> Result<WorkerInfo, ClientError> {
        Self::required(
            self.post("/api/workers", body, Duration::from_secs(10))
                .await?,
        )
    }

    /// Deregisters this worker as it exits (`DELETE /api/workers/{id}`): it is given no more
    /// leases and is listed with the time it left.
    pub async fn deregister(&self, worker_id: &str) -> Result<WorkerInfo, ClientError> {
        Self::required(
            self.call::<(), _>(
                reqwest::Method::DELETE,
                &format!("/api/workers/{worker_id}"),
                None,
                Duration::from_secs(5),
            )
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
