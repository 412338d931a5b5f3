//! The auth matrix: every operation of the OpenAPI document and every dashboard page, × no
//! token, a wrong token and the right one, × a coordinator that listens on loopback (GETs are
//! open) and one that does not. The answer must be what the document and docs/architecture.md
//! §Coordinator say: 401 exactly when the token is required and missing or wrong; never 401
//! with the right token; `/healthz` and `/api/openapi.json` always open.

use super::tests::{TOKEN, state};
use crate::state::AppState;
use axum::body::Body;
use axum::http::{Request, StatusCode};
use tower::ServiceExt;

/// Every (method, uri) of the document, path parameters filled in, plus the dashboard's pages.
async fn every_route(state: &AppState) -> Vec<(String, String)> {
    let response = crate::app::app(state.clone())
        .oneshot(
            Request::get("/api/openapi.json")
                .body(Body::empty())
                .unwrap(),
        )
        .await
        .unwrap();
    assert_eq!(response.status(), StatusCode::OK);
    let bytes = http_body_util::BodyExt::collect(response.into_body())
        .await
        .unwrap()
        .to_bytes();
    let doc: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
    let mut routes = Vec::new();
    for (path, item) in doc["paths"].as_object().unwrap() {
        let uri = path.replace("{id}", "x").replace("{name}", "x");
        assert!(!uri.contains('{'), "a path parameter not filled in: {path}");
        for method in item.as_object().unwrap().keys() {
            if ["get", "post", "put", "delete"].contains(&method.as_str()) {
                routes.push((method.to_uppercase(), uri.clone()));
            }
        }
    }
    assert!(routes.len() >= 26, "{} operations", routes.len());
    for page in [
        "/",
        "/runs/x",
        "/runs/x/sweep",
        "/runs/x/relevancy",
        "/jobs",
        "/workers",
    ] {
        routes.push(("GET".into(), page.into()));
    }
    routes.push(("GET".into(), "/jobs/x/files/a.png".into()));
    routes
}

async fn status(state: &AppState, method: &str, uri: &str, token: Option<&str>) -> StatusCode {
    let mut request = Request::builder()
        .method(method)
        .uri(uri)
        .header("content-type", "application/json");
    if let Some(token) = token {
        request = request.header("authorization", format!("Bearer {token}"));
    }
    let body = if method == "GET" { "" } else { "{}" };
    crate::app::app(state.clone())
        .oneshot(request.body(Body::from(body)).unwrap())
        .await
        .unwrap()
        .status()
}

#[tokio::test]
async fn every_route_answers_401_exactly_when_the_token_is_required_and_wrong() {
    let (_dir, closed) = state().await;
    let mut open = closed.clone();
    open.open_reads = true;
    let routes = every_route(&closed).await;
    let mut checked = 0;
    for (listen, state) in [("non-loopback", &closed), ("loopback", &open)] {
        for (method, uri) in &routes {
            let needs_token = !(method == "GET" && state.open_reads);
            for (what, token) in [
                ("no token", None),
                ("a wrong token", Some("wrong-token-456")),
                ("the right token", Some(TOKEN)),
            ] {
                let got = status(state, method, uri, token).await;
                let refused = got == StatusCode::UNAUTHORIZED;
                let should_refuse = needs_token && token != Some(TOKEN);
                assert_eq!(
                    refused, should_refuse,
                    "{listen}: {method} {uri} with {what} answered {got}"
                );
                assert!(!got.is_server_error(), "{listen}: {method} {uri}: {got}");
                checked += 1;
            }
        }
    }
    for public in ["/healthz", "/api/openapi.json"] {
        assert_eq!(
            status(&closed, "GET", public, None).await,
            StatusCode::OK,
            "{public}"
        );
    }
    assert!(checked >= 2 * 3 * 33, "{checked} cases");
}
