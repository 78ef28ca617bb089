//! The checks of a graph's Zenoh links: passwords (`auth`) and TLS certificates (`tls`).

use super::*;

pub(super) fn check_auth(a: &ZenohAuth, at: &Where) -> Result<(), GraphError> {
    let bad = |u: &str| u.is_empty() || u.contains(':');
    if bad(&a.user) {
        return Err(at.fail(None, "auth: `user` must be non-empty without ':'".into()));
    }
    if let Some(u) = a.users.iter().find(|u| bad(u)) {
        return Err(at.fail(
            None,
            format!("auth: `users` entry {u:?} must be non-empty without ':'"),
        ));
    }
    if !a.users.is_empty() && !a.users.contains(&a.user) {
        return Err(at.fail(
            None,
            format!(
                "auth: `user` {:?} is not in `users` {:?}: access control would lock the graph's own nodes out",
                a.user, a.users
            ),
        ));
    }
    for (field, path) in [
        ("password_file", &a.password_file),
        ("dictionary_file", &a.dictionary_file),
    ] {
        if path.is_empty() {
            return Err(at.fail(None, format!("auth: `{field}` must name a file")));
        }
    }
    Ok(())
}

/// `tls:` and the hosts' endpoints agree: with `tls:` every endpoint is `tls/…` and names its
/// three files; without it none is (a `tls/` endpoint would have no certificate to present).
pub(super) fn check_tls(
    tls: Option<&ZenohTls>,
    hosts: &BTreeMap<String, Option<String>>,
    at: &Where,
) -> Result<(), GraphError> {
    let endpoints = hosts.iter().filter_map(|(h, e)| e.as_ref().map(|e| (h, e)));
    match tls {
        Some(t) => {
            for (field, path) in [
                ("ca", &t.ca),
                ("certificate", &t.certificate),
                ("key", &t.key),
            ] {
                if path.is_empty() {
                    return Err(at.fail(None, format!("tls: `{field}` must name a file")));
                }
            }
            if let Some((h, e)) = endpoints.into_iter().find(|(_, e)| !e.starts_with("tls/")) {
                return Err(at.fail(
                    None,
                    format!("tls: host '{h}' has endpoint {e}: with `tls:` every endpoint is `tls/ADDRESS:PORT`"),
                ));
            }
        }
        None => {
            if let Some((h, e)) = endpoints.into_iter().find(|(_, e)| e.starts_with("tls/")) {
                return Err(at.fail(
                    None,
                    format!("host '{h}' has a TLS endpoint {e} but the graph has no `tls:` (ca, certificate, key)"),
                ));
            }
        }
    }
    Ok(())
}
