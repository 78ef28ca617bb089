//! The AWS command line's shared files (`aws configure`): credentials and region for an S3
//! store whose environment does not name them, as the AWS SDKs read them.
//!
//! - Profile: `AWS_PROFILE`, else `default`.
//! - Credentials: `AWS_SHARED_CREDENTIALS_FILE`, else `~/.aws/credentials`, section `[profile]`:
//!   `aws_access_key_id`, `aws_secret_access_key`, `aws_session_token`. Taken only where the
//!   environment names no credential at all (`AWS_ACCESS_KEY_ID`, `AWS_SECRET_ACCESS_KEY`,
//!   `AWS_SESSION_TOKEN`, `AWS_TOKEN`) and the profile has both a key and a secret: a key from
//!   one place and a secret or token from another would be neither.
//! - Config: `AWS_CONFIG_FILE`, else `~/.aws/config`, section `[profile NAME]` (`[default]` for
//!   the default profile): `region` where neither `AWS_REGION` nor `AWS_DEFAULT_REGION` is set,
//!   `endpoint_url` (an S3-compatible store) where neither `AWS_ENDPOINT` nor `AWS_ENDPOINT_URL` is.
//!
//! Values are returned as `object_store` configuration keys; none is ever printed.

use std::path::PathBuf;

/// The configuration the shared files add to the environment's, for `env` (the process's
/// environment, as a lookup).
pub(crate) fn options(env: impl Fn(&str) -> Option<String>) -> Vec<(&'static str, String)> {
    let set = |k: &str| env(k).is_some_and(|v| !v.is_empty());
    let profile = env("AWS_PROFILE")
        .filter(|p| !p.is_empty())
        .unwrap_or_else(|| "default".into());
    let home = env("HOME").map(PathBuf::from);
    let file = |var: &str, name: &str| {
        env(var)
            .map(PathBuf::from)
            .or_else(|| home.as_ref().map(|h| h.join(".aws").join(name)))
            .and_then(|p| std::fs::read_to_string(p).ok())
            .unwrap_or_default()
    };
    let mut out = Vec::new();
    let env_names_one = [
        "AWS_ACCESS_KEY_ID",
        "AWS_SECRET_ACCESS_KEY",
        "AWS_SESSION_TOKEN",
        "AWS_TOKEN",
    ]
    .iter()
    .any(|k| set(k));
    let creds = section(
        &file("AWS_SHARED_CREDENTIALS_FILE", "credentials"),
        &profile,
    );
    let key = lookup(&creds, "aws_access_key_id");
    let secret = lookup(&creds, "aws_secret_access_key");
    if !env_names_one && let (Some(key), Some(secret)) = (key, secret) {
        out.push(("aws_access_key_id", key));
        out.push(("aws_secret_access_key", secret));
        if let Some(token) = lookup(&creds, "aws_session_token") {
            out.push(("aws_session_token", token));
        }
    }
    // The config file names other profiles `[profile NAME]`, the default one `[default]`.
    let header = match profile.as_str() {
        "default" => "default".to_string(),
        p => format!("profile {p}"),
    };
    let config = section(&file("AWS_CONFIG_FILE", "config"), &header);
    if !set("AWS_REGION")
        && !set("AWS_DEFAULT_REGION")
        && let Some(v) = lookup(&config, "region")
    {
        out.push(("aws_region", v));
    }
    if !set("AWS_ENDPOINT")
        && !set("AWS_ENDPOINT_URL")
        && let Some(v) = lookup(&config, "endpoint_url")
    {
        out.push(("aws_endpoint", v));
    }
    out
}

/// The `key = value` lines of section `[name]` of an INI text (comments and blank lines left
/// out; keys lower-cased).
fn section(text: &str, name: &str) -> Vec<(String, String)> {
    let mut inside = false;
    let mut out = Vec::new();
    for line in text.lines().map(str::trim) {
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        if let Some(h) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            inside = h.trim() == name;
            continue;
        }
        if inside && let Some((k, v)) = line.split_once('=') {
            out.push((k.trim().to_ascii_lowercase(), v.trim().to_string()));
        }
    }
    out
}

fn lookup(section: &[(String, String)], key: &str) -> Option<String> {
    section
        .iter()
        .find(|(k, v)| k == key && !v.is_empty())
        .map(|(_, v)| v.clone())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn home(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("sh-aws-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(d.join(".aws")).unwrap();
        std::fs::write(
            d.join(".aws/credentials"),
            "# aws configure\n[default]\naws_access_key_id = AKDEFAULT\naws_secret_access_key = \
             s3cret\n\n[lab]\naws_access_key_id=AKLAB\naws_secret_access_key=labsecret\n\
             aws_session_token = tok\n",
        )
        .unwrap();
        std::fs::write(
            d.join(".aws/config"),
            "[default]\nregion = eu-west-1\n[profile lab]\nregion = us-east-2\nendpoint_url = \
             http://127.0.0.1:9000\n[lab]\nregion = wrong-section\n",
        )
        .unwrap();
        d
    }

    fn run(env: &[(&str, &str)], home: &std::path::Path) -> HashMap<&'static str, String> {
        let mut vars: HashMap<String, String> = env
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect();
        vars.insert("HOME".into(), home.display().to_string());
        options(|k| vars.get(k).cloned()).into_iter().collect()
    }

    #[test]
    fn the_default_profile_and_a_named_one_are_read_as_the_sdks_read_them() {
        let h = home("profiles");
        let got = run(&[], &h);
        assert_eq!(got["aws_access_key_id"], "AKDEFAULT");
        assert_eq!(got["aws_secret_access_key"], "s3cret");
        assert_eq!(got["aws_region"], "eu-west-1");
        assert!(!got.contains_key("aws_session_token") && !got.contains_key("aws_endpoint"));

        let got = run(&[("AWS_PROFILE", "lab")], &h);
        assert_eq!(got["aws_access_key_id"], "AKLAB");
        assert_eq!(got["aws_session_token"], "tok");
        assert_eq!(
            got["aws_region"], "us-east-2",
            "[profile lab] in config, not [lab]"
        );
        assert_eq!(got["aws_endpoint"], "http://127.0.0.1:9000");
        std::fs::remove_dir_all(h).unwrap();
    }

    #[test]
    fn the_environment_wins_and_a_key_is_never_mixed_with_another_places_secret() {
        let h = home("env");
        let got = run(
            &[
                ("AWS_ACCESS_KEY_ID", "AKENV"),
                ("AWS_REGION", "ap-south-1"),
                ("AWS_ENDPOINT", "http://x"),
                ("AWS_PROFILE", "lab"),
            ],
            &h,
        );
        assert!(got.is_empty(), "{:?}", got.keys());
        // A secret or token in the environment: the profile's key is not paired with it.
        for var in ["AWS_SECRET_ACCESS_KEY", "AWS_SESSION_TOKEN"] {
            let got = run(&[(var, "from-env")], &h);
            assert!(!got.contains_key("aws_access_key_id"), "{var}");
            assert_eq!(
                got["aws_region"], "eu-west-1",
                "{var}: the region still comes"
            );
        }
        // A profile with a key and no secret gives no credentials.
        std::fs::write(
            h.join(".aws/credentials"),
            "[default]\naws_access_key_id = AK\n",
        )
        .unwrap();
        assert!(!run(&[], &h).contains_key("aws_access_key_id"));
        // No files at all: nothing, and no error.
        let empty = h.join("nowhere");
        assert!(run(&[], &empty).is_empty());
        std::fs::remove_dir_all(h).unwrap();
    }
}
