//! Calling the coordinator's REST API from its own command line (`submit`, `status`, `demo`).

use anyhow::{Context, Result, bail};

/// Sends a request and decodes its JSON answer; a non-success status becomes an error that
/// carries the coordinator's message.
pub async fn send<T: serde::de::DeserializeOwned>(request: reqwest::RequestBuilder) -> Result<T> {
    let response = request
        .send()
        .await
        .context("the coordinator did not answer")?;
    let status = response.status();
    let text = response.text().await?;
    if !status.is_success() {
        bail!("the coordinator answered {status}: {text}");
    }
    Ok(serde_json::from_str(&text)?)
}
