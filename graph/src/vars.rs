//! Graph-file variables: `${NAME}` is replaced by `--set NAME=value`, `${NAME:-default}` falls
//! back to `default` (which may itself hold `${…}`).
//!
//! Values go into the *parsed* tree, as the string scalars they appear in, never into the YAML
//! text: a value is data, so quotes, commas, brackets or newlines in it are kept literally and
//! cannot add an argument, a key or a node (a job parameter that reaches `--set` from a Slurm
//! array or a web form must not be able to run a command). Variables therefore go in string
//! values only (`args`, `env`, paths, endpoints), not in keys or numbers.

use std::collections::{BTreeSet, HashMap};
use yaml_serde::Value;

/// Why a substitution failed, and the variable it is about (to find its line).
#[derive(Debug, PartialEq)]
pub struct VarError {
    pub name: Option<String>,
    pub why: String,
}

/// Replace every `${…}` in the string values of `tree` (not in its keys) from `vars`.
pub fn substitute(tree: &mut Value, vars: &HashMap<String, String>) -> Result<(), VarError> {
    match tree {
        Value::String(s) if s.contains("${") => *s = expand(s, vars)?,
        Value::Sequence(items) => {
            for v in items {
                substitute(v, vars)?;
            }
        }
        Value::Mapping(m) => {
            for (_, v) in m.iter_mut() {
                substitute(v, vars)?;
            }
        }
        Value::Tagged(t) => substitute(&mut t.value, vars)?,
        _ => {}
    }
    Ok(())
}

/// Every variable name the string values of `tree` mention, defaults' included.
pub fn names(tree: &Value) -> BTreeSet<String> {
    let mut out = BTreeSet::new();
    let mut walk = vec![tree];
    while let Some(v) = walk.pop() {
        match v {
            Value::String(s) => {
                let mut rest = s.as_str();
                while let Some(i) = rest.find("${") {
                    rest = &rest[i + 2..];
                    let end = rest.find(['}', ':', '$']).unwrap_or(rest.len());
                    out.insert(rest[..end].to_string());
                }
            }
            Value::Sequence(items) => walk.extend(items),
            Value::Mapping(m) => walk.extend(m.values()),
            Value::Tagged(t) => walk.push(&t.value),
            _ => {}
        }
    }
    out
}

/// The variable a graph file's reader sets to the file's own directory (absolute), so a graph
/// can name the files beside it wherever it is run from: `${GRAPH_DIR:-graph}/python`. It is
/// never "unused".
pub const GRAPH_DIR: &str = "GRAPH_DIR";

/// `--set` names the graph does not use: an error naming them and the names it does use (a
/// misspelt `--set CLIP=3` would otherwise be ignored and the default taken).
pub fn unused(vars: &HashMap<String, String>, used: &BTreeSet<String>) -> Result<(), String> {
    let mut extra: Vec<&str> = vars
        .keys()
        .filter(|k| !used.contains(*k) && *k != GRAPH_DIR)
        .map(String::as_str)
        .collect();
    if extra.is_empty() {
        return Ok(());
    }
    extra.sort_unstable();
    let known = if used.is_empty() {
        "it has no ${…} variables".to_string()
    } else {
        format!(
            "it uses {}",
            used.iter().cloned().collect::<Vec<_>>().join(", ")
        )
    };
    Err(format!(
        "--set {}: the graph has no such variable ({known})",
        extra.join(", ")
    ))
}

/// How deep defaults may nest (`${A:-${B:-${C}}}` is 3): deeper is an error, not a stack
/// overflow.
pub const MAX_NESTING: usize = 16;

/// One string with its `${…}` replaced.
pub fn expand(s: &str, vars: &HashMap<String, String>) -> Result<String, VarError> {
    expand_nested(s, vars, 0)
}

fn expand_nested(
    s: &str,
    vars: &HashMap<String, String>,
    depth: usize,
) -> Result<String, VarError> {
    if depth > MAX_NESTING {
        return Err(VarError {
            name: None,
            why: format!("${{…}} defaults nested deeper than {MAX_NESTING}"),
        });
    }
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(start) = rest.find("${") {
        out.push_str(&rest[..start]);
        let body = &rest[start + 2..];
        let Some(end) = closing_brace(body) else {
            return Err(VarError {
                name: None,
                why: format!("unterminated ${{…}} in '{s}'"),
            });
        };
        let inner = &body[..end];
        let (name, default) = match inner.split_once(":-") {
            Some((n, d)) => (n, Some(d)),
            None => (inner, None),
        };
        match (vars.get(name), default) {
            (Some(v), _) => out.push_str(v),
            (None, Some(d)) => out.push_str(&expand_nested(d, vars, depth + 1)?),
            (None, None) => {
                return Err(VarError {
                    name: Some(name.to_string()),
                    why: format!("variable ${{{name}}} is not set (pass --set {name}=VALUE)"),
                });
            }
        }
        rest = &body[end + 1..];
    }
    out.push_str(rest);
    Ok(out)
}

/// The index in `body` (what follows a `${`) of its matching `}`, counting nested `${`.
fn closing_brace(body: &str) -> Option<usize> {
    let bytes = body.as_bytes();
    let mut depth = 1usize;
    let mut k = 0;
    while k < bytes.len() {
        if bytes[k] == b'$' && bytes.get(k + 1) == Some(&b'{') {
            depth += 1;
            k += 2;
            continue;
        }
        if bytes[k] == b'}' {
            depth -= 1;
            if depth == 0 {
                return Some(k);
            }
        }
        k += 1;
    }
    None
}

/// The first line (1-based) of `text` that mentions variable `name`.
pub fn line_of(text: &str, name: &str) -> Option<usize> {
    let (plain, with_default) = (format!("${{{name}}}"), format!("${{{name}:-"));
    text.lines()
        .position(|l| l.contains(&plain) || l.contains(&with_default))
        .map(|i| i + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vars(kv: &[(&str, &str)]) -> HashMap<String, String> {
        kv.iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    #[test]
    fn defaults_may_name_other_variables() {
        let v = vars(&[("DATA", "/d")]);
        let got = expand("a: ${WILOR:-${DATA}/wilor} ${DATA} ${X:-x}", &v).unwrap();
        assert_eq!(got, "a: /d/wilor /d x");
        let set = vars(&[("WILOR", "/w")]);
        assert_eq!(expand("${WILOR:-${DATA}/wilor}", &set).unwrap(), "/w");
        let err = expand("${WILOR:-${DATA}/wilor}", &HashMap::new()).unwrap_err();
        assert_eq!(err.name.as_deref(), Some("DATA"));
        assert!(err.why.contains("${DATA} is not set"), "{err:?}");
        let err = expand("${A:-${B}", &v).unwrap_err();
        assert!(err.why.contains("unterminated"), "{err:?}");
        let deep = |n: usize| "${A:-".repeat(n) + "x" + &"}".repeat(n);
        assert_eq!(expand(&deep(MAX_NESTING), &v).unwrap(), "x");
        let err = expand(&deep(100_000), &v).unwrap_err();
        assert!(err.why.contains("nested deeper than 16"), "{err:?}");
    }

    #[test]
    fn a_value_is_one_scalar_whatever_it_holds() {
        let mut tree: Value =
            yaml_serde::from_str("args: [\"--out\", \"${OUT}/x\"]\nn: 3\n").unwrap();
        let evil = "o\", \"--chunk\", \"7\"]\n  - id: evil\n    exec: /bin/sh\n#";
        substitute(&mut tree, &vars(&[("OUT", evil)])).unwrap();
        let args = tree["args"].as_sequence().unwrap();
        assert_eq!(args.len(), 2);
        assert_eq!(args[1].as_str().unwrap(), format!("{evil}/x"));
        assert_eq!(tree["n"].as_u64(), Some(3));
    }

    #[test]
    fn names_are_found_in_values_and_defaults_and_unused_ones_are_refused() {
        let tree: Value =
            yaml_serde::from_str("a: [\"${X:-${Y}}\", \"${Z}\"]\nb: {c: \"p/${W:-w}\"}\n").unwrap();
        let used = names(&tree);
        assert_eq!(
            used.iter().map(String::as_str).collect::<Vec<_>>(),
            ["W", "X", "Y", "Z"]
        );
        assert!(unused(&vars(&[("X", "1")]), &used).is_ok());
        let err = unused(&vars(&[("CLIP", "3")]), &used).unwrap_err();
        assert!(
            err.contains("--set CLIP") && err.contains("W, X, Y, Z"),
            "{err}"
        );
    }

    #[test]
    fn the_line_of_a_variable() {
        let text = "a: 1\nb: \"${X:-2}\"\nc: \"${Y}\"\n";
        assert_eq!(line_of(text, "X"), Some(2));
        assert_eq!(line_of(text, "Y"), Some(3));
        assert_eq!(line_of(text, "Q"), None);
    }
}
