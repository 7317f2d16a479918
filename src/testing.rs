//! The test engines' fixtures, shared by the unit tests, the integration tests and the
//! benches: a fresh PostgreSQL database on the server `BRIDGESEG_TEST_POSTGRES` names and a
//! fresh bucket on the S3-compatible server `BRIDGESEG_TEST_S3` names (scripts/engines starts
//! both on 127.0.0.1). Not used by the service itself.

/// A name no earlier call in any process returned: `prefix` and a random suffix.
fn unique(prefix: &str) -> String {
    format!("{prefix}{}", &uuid::Uuid::new_v4().simple().to_string()[..16])
}

/// A new, empty database on the PostgreSQL server `admin` (a superuser URL), as a URL.
pub async fn fresh_postgres_on(admin: &str) -> anyhow::Result<String> {
    let name = unique("t_");
    let pool = sqlx::PgPool::connect(admin).await?;
    sqlx::query(&format!("CREATE DATABASE {name}")).execute(&pool).await?;
    pool.close().await;
    let mut url = url::Url::parse(admin)?;
    url.set_path(&name);
    Ok(url.to_string())
}

/// A new database on the test server `BRIDGESEG_TEST_POSTGRES`, or `None` when it is unset
/// (an error when `BRIDGESEG_REQUIRE_POSTGRES` says it must be set).
pub async fn fresh_postgres() -> Option<String> {
    let Ok(admin) = std::env::var("BRIDGESEG_TEST_POSTGRES") else {
        assert!(std::env::var_os("BRIDGESEG_REQUIRE_POSTGRES").is_none(), "BRIDGESEG_REQUIRE_POSTGRES is set but BRIDGESEG_TEST_POSTGRES is not");
        return None;
    };
    Some(fresh_postgres_on(&admin).await.expect("a database on the test PostgreSQL server"))
}

/// A new, empty bucket on the test S3 server `BRIDGESEG_TEST_S3`, as `s3://BUCKET/prefix`,
/// or `None` when it is unset (an error when `BRIDGESEG_REQUIRE_S3` says it must be set).
pub async fn fresh_bucket(prefix: &str) -> Option<String> {
    let Ok(endpoint) = std::env::var("BRIDGESEG_TEST_S3") else {
        assert!(std::env::var_os("BRIDGESEG_REQUIRE_S3").is_none(), "BRIDGESEG_REQUIRE_S3 is set but BRIDGESEG_TEST_S3 is not");
        return None;
    };
    let bucket = unique("t-");
    let r = reqwest::Client::new().put(format!("{endpoint}/{bucket}")).send().await.expect("the test S3 server answers");
    assert!(r.status().is_success(), "create bucket: {}", r.status());
    Some(format!("s3://{bucket}/{prefix}"))
}
