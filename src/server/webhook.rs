//! Job webhooks: when a job ends, its JSON (as `GET /v1/jobs/{id}` answers it) is POSTed to
//! the job's `callback_url`.
//!
//! The URL is parsed (`url` crate) and checked after parsing: scheme http or https, no user
//! info, host in `webhook_hosts`, port in `webhook_ports` (80 and 443 by default), and no
//! control characters or spaces in the text as given (a WHATWG parser silently drops CR/LF,
//! so the raw text is checked first). The request goes through reqwest with redirects off
//! and a 10 s timeout; a 3xx or 4xx answer is final, a 5xx, 429 or a network error is
//! retried 5 times with backoff 1, 2, 4, 8 s.
//!
//! Signature: `X-Bridgeseg-Timestamp: UNIX_SECONDS` and
//! `X-Bridgeseg-Signature: sha256=HEX(HMAC-SHA256(secret, "{timestamp}.{body}"))`; a receiver
//! recomputes it and refuses timestamps older than a few minutes, which stops replays.

use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use hmac::Mac;

use super::{AppState, Config};

/// Attempts of one delivery.
const ATTEMPTS: u32 = 5;

/// Whether `url` may be a callback: `Ok(parsed)` or the reason it may not.
pub fn check_callback(config: &Config, raw: &str) -> Result<url::Url, String> {
    if raw.chars().any(|c| c.is_control() || c.is_whitespace()) {
        return Err("callback_url must not contain spaces or control characters".into());
    }
    let url = url::Url::parse(raw).map_err(|e| format!("callback_url is not a URL: {e}"))?;
    if !matches!(url.scheme(), "http" | "https") {
        return Err("callback_url must be an http:// or https:// URL".into());
    }
    if !url.username().is_empty() || url.password().is_some() {
        return Err("callback_url must not carry a user name or password".into());
    }
    let host = url.host_str().ok_or("callback_url has no host")?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if !config.webhook_hosts.iter().any(|h| h.trim_start_matches('[').trim_end_matches(']').eq_ignore_ascii_case(host)) {
        return Err(format!("host {host:?} is not in the server's webhook_hosts"));
    }
    let port = url.port_or_known_default().ok_or("callback_url has no port")?;
    if !config.webhook_ports.contains(&port) {
        return Err(format!("port {port} is not in the server's webhook_ports"));
    }
    Ok(url)
}

/// `sha256=HEX` of HMAC-SHA256(secret, "{timestamp}.{body}").
pub fn signature(secret: &str, timestamp: u64, body: &str) -> String {
    let mut mac = hmac::Hmac::<sha2::Sha256>::new_from_slice(secret.as_bytes()).expect("any key length");
    mac.update(timestamp.to_string().as_bytes());
    mac.update(b".");
    mac.update(body.as_bytes());
    format!("sha256={}", hex::encode(mac.finalize().into_bytes()))
}

/// The client of every delivery: no redirects, 10 s timeout.
pub fn client() -> reqwest::Client {
    reqwest::Client::builder()
        .redirect(reqwest::redirect::Policy::none())
        .timeout(Duration::from_secs(10))
        .user_agent(concat!("bridgeseg/", env!("CARGO_PKG_VERSION")))
        .build()
        .expect("a reqwest client with these settings builds")
}

/// POST the finished job's JSON to its callback_url, if it has one (in the background).
pub async fn notify(st: &Arc<AppState>, id: &str) {
    let Ok(Some(r)) = crate::store::jobs::get_any(&st.db, id).await else { return };
    let params: serde_json::Value = serde_json::from_str(&r.params).unwrap_or_default();
    let Some(raw) = params["callback_url"].as_str() else { return };
    let (Ok(url), Some(secret)) = (check_callback(&st.config, raw), st.config.webhook_secret.clone()) else { return };
    let body = super::http::job_json(&r).to_string();
    let (st, id) = (st.clone(), id.to_string());
    tokio::spawn(async move {
        let mut wait = Duration::from_secs(1);
        for attempt in 1..=ATTEMPTS {
            let ts = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
            let sent = st
                .http
                .post(url.clone())
                .header("content-type", "application/json")
                .header("x-bridgeseg-timestamp", ts.to_string())
                .header("x-bridgeseg-signature", signature(&secret, ts, &body))
                .body(body.clone())
                .send()
                .await;
            let retry = match sent {
                Ok(resp) if resp.status().is_success() => return,
                Ok(resp) => {
                    let s = resp.status();
                    tracing::warn!(job = %id, status = %s, attempt, "webhook answered with an error");
                    s.is_server_error() || s == reqwest::StatusCode::TOO_MANY_REQUESTS
                }
                Err(e) => {
                    tracing::warn!(job = %id, error = %e, attempt, "webhook delivery failed");
                    true
                }
            };
            if !retry || st.stopping.load(Ordering::SeqCst) {
                return;
            }
            tokio::time::sleep(wait).await;
            wait *= 2;
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> Config {
        Config { webhook_hosts: vec!["127.0.0.1".into(), "hooks.example".into()], webhook_ports: vec![80, 443, 9000], ..Config::default() }
    }

    #[test]
    fn callbacks_are_checked_after_parsing() {
        let c = config();
        assert!(check_callback(&c, "http://127.0.0.1:9000/hook").is_ok());
        assert!(check_callback(&c, "https://hooks.example/x?y=1").is_ok());
        for (bad, why) in [
            ("http://127.0.0.1:9000/a\r\nHost: evil", "control"),
            ("http://127.0.0.1:1@evil.example/", "user"),
            ("http://user:pw@127.0.0.1:9000/", "user"),
            ("http://127.0.0.1:22/", "port"),
            ("ftp://127.0.0.1/", "http"),
            ("http://evil.example/", "host"),
            ("http://HOOKS.example.evil.example/", "host"),
        ] {
            let e = check_callback(&c, bad).expect_err(bad);
            assert!(e.contains(why), "{bad}: {e}");
        }
    }

    #[test]
    fn the_signature_covers_the_timestamp() {
        let a = signature("s", 1, "{}");
        assert_ne!(a, signature("s", 2, "{}"));
        assert_ne!(a, signature("t", 1, "{}"));
        assert!(a.starts_with("sha256=") && a.len() == 7 + 64);
    }
}
