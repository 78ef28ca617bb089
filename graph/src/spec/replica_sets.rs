//! Replica sets: hosts that share a node's work (`workers: {replicas: [gpu1, gpu2]}`), their
//! expansion into one node per member, and the rules a set's edges follow.

use super::*;

/// Plain hosts (name → endpoint) and replica sets (name → member hosts), each checked: a set
/// lists two or more distinct declared hosts with endpoints.
#[allow(clippy::type_complexity)]
pub(super) fn split_hosts(
    raw: BTreeMap<String, RawHost>,
    at: &Where,
) -> Result<
    (
        BTreeMap<String, Option<String>>,
        BTreeMap<String, Vec<String>>,
    ),
    GraphError,
> {
    let (mut hosts, mut sets) = (BTreeMap::new(), BTreeMap::new());
    for (name, h) in raw {
        match (h.zenoh, h.replicas) {
            (Some(z), None) => _ = hosts.insert(name, Some(z)),
            (None, Some(r)) => _ = sets.insert(name, r),
            _ => {
                return Err(at.fail(
                    None,
                    format!(
                        "host '{name}': give exactly one of `zenoh: ENDPOINT` (a host) or \
                         `replicas: [HOST, …]` (a replica set)"
                    ),
                ));
            }
        }
    }
    for (name, members) in &sets {
        let mut seen = std::collections::BTreeSet::new();
        for m in members {
            if !matches!(hosts.get(m), Some(Some(_))) {
                return Err(at.fail(
                    None,
                    format!(
                        "replica set '{name}': '{m}' is not a declared host with a zenoh endpoint \
                         (declared: {})",
                        hosts.keys().cloned().collect::<Vec<_>>().join(", ")
                    ),
                ));
            }
            if !seen.insert(m) {
                return Err(at.fail(None, format!("replica set '{name}' lists '{m}' twice")));
            }
        }
        if members.is_empty() {
            return Err(at.fail(None, format!("replica set '{name}' lists no host")));
        }
    }
    Ok((hosts, sets))
}

/// Every node declared on a replica set becomes one node per member host, `{id}@{host}`, whose
/// inputs from nodes of the same set read that host's copies. The replicas, by new id.
pub(super) fn expand_replicas(
    raw: &mut RawGraph,
    sets: &BTreeMap<String, Vec<String>>,
) -> HashMap<String, Replica> {
    let set_of = |n: &RawNode| n.host.as_ref().filter(|h| sets.contains_key(*h)).cloned();
    let in_set: HashMap<String, String> = raw
        .nodes
        .iter()
        .filter_map(|n| Some((n.id.clone(), set_of(n)?)))
        .collect();
    let mut replicas = HashMap::new();
    let mut nodes = Vec::new();
    for n in std::mem::take(&mut raw.nodes) {
        let Some(set) = set_of(&n) else {
            nodes.push(n);
            continue;
        };
        let members = &sets[&set];
        for (index, host) in members.iter().enumerate() {
            let mut copy = n.clone();
            copy.id = format!("{}@{host}", n.id);
            copy.host = Some(host.clone());
            for input in copy.inputs.values_mut() {
                let from = match input {
                    RawInput::Short(f) => f,
                    RawInput::Long(l) => &mut l.from,
                };
                if let Some((node, output)) = from.split_once('/')
                    && in_set.get(node) == Some(&set)
                {
                    *from = format!("{node}@{host}/{output}");
                }
            }
            let replica = Replica {
                base: n.id.clone(),
                set: set.clone(),
                index,
                of: members.len(),
            };
            replicas.insert(copy.id.clone(), replica);
            nodes.push(copy);
        }
    }
    raw.nodes = nodes;
    replicas
}

/// Each replica set reads exactly one stream from outside (the work it shares), losslessly;
/// something outside reads its outputs (how a clip is known done); no edge joins two sets.
pub(super) fn check_replica_sets(
    sets: &BTreeMap<String, Vec<String>>,
    nodes: &[Node],
    edges: &[Edge],
    at: &Where,
) -> Result<Vec<ReplicaSet>, GraphError> {
    let set_of = |id: &str| {
        nodes
            .iter()
            .find(|n| n.id == id)
            .and_then(|n| n.replica.as_ref())
    };
    let mut out = Vec::new();
    for (name, hosts) in sets {
        let mut sources = std::collections::BTreeSet::new();
        let mut outgoing = std::collections::BTreeSet::new();
        for e in edges {
            let (from, to) = (set_of(&e.from_node), set_of(&e.to_node));
            let into = to.is_some_and(|r| &r.set == name) && from.is_none_or(|r| &r.set != name);
            let out_of = from.is_some_and(|r| &r.set == name) && to.is_none_or(|r| &r.set != name);
            if !(into || out_of) {
                continue;
            }
            if from.is_some() && to.is_some() {
                return Err(at.fail(
                    Some(&e.to_node),
                    format!(
                        "input '{}' joins two replica sets ({} → {}): a set's outputs go to \
                         nodes outside any set",
                        e.input, e.from_node, e.to_node
                    ),
                ));
            }
            if e.policy == Policy::Lossy {
                return Err(at.fail(
                    Some(&e.to_node),
                    format!(
                        "input '{}' crosses replica set '{name}' and must be lossless (its clips \
                         are a work queue)",
                        e.input
                    ),
                ));
            }
            if into {
                sources.insert((e.from_node.clone(), e.output.clone()));
            } else if let Some(r) = from {
                outgoing.insert((r.base.clone(), e.to_node.clone(), e.input.clone()));
            }
        }
        let first = nodes
            .iter()
            .find(|n| n.replica.as_ref().is_some_and(|r| &r.set == name))
            .map(|n| n.id.clone());
        let fail = |why: String| at.fail(first.as_deref(), why);
        let Some(source) = sources.iter().next().cloned() else {
            return Err(fail(format!(
                "replica set '{name}': its nodes read nothing from outside it, so there is no \
                 work to share"
            )));
        };
        if sources.len() > 1 {
            let names: Vec<String> = sources.iter().map(|(n, o)| format!("{n}/{o}")).collect();
            return Err(fail(format!(
                "replica set '{name}': its nodes read {} streams from outside it ({}); a set \
                 shares the clips of exactly one",
                sources.len(),
                names.join(", ")
            )));
        }
        if outgoing.is_empty() {
            return Err(fail(format!(
                "replica set '{name}': nothing outside it reads its outputs, so no clip could be \
                 known done"
            )));
        }
        out.push(ReplicaSet {
            name: name.clone(),
            hosts: hosts.clone(),
            source,
            outgoing: outgoing.into_iter().collect(),
        });
    }
    Ok(out)
}
