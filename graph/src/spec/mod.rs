//! Graph file model, loading and validation.
//!
//! ```yaml
//! graph: infer
//! hosts: { capture: {zenoh: "tcp/10.0.0.2:7447"} }   # optional; nodes default to `local`
//! nodes:
//!   - id: ingest
//!     kind: ingest                    # built-in node (`stablehand node ingest`) …
//!     args: ["--clips", "${CLIPS}"]
//!     outputs: { obs: {schema: observations, max_bytes: 2MiB, history: 1} }
//!   - id: world
//!     exec: /usr/local/bin/my-world   # … or any executable
//!     host: capture
//!     inputs: { obs: {from: ingest/obs, queue: 4, policy: lossless, timeout_ms: 500} }
//!     outputs: { world: {schema: world_observations, max_bytes: 256KiB} }
//! record: { path: "runs/${RUN_ID}.mcap", topics: [ingest/obs] }   # adds node `record`
//! ```
//!
//! A node with `each: [a, b]` stands for one node per item, `{each}` in its id, args, env values
//! and inputs replaced by the item (`id: "{each}"`).
//!
//! A host entry may instead be a replica set, `workers: {replicas: [gpu1, gpu2]}`: each node
//! with `host: workers` runs once per member as `{id}@{member}`, and the set shares the clips of
//! the one stream it reads from outside as a work queue (`replica`, `graph/README.md`).
//!
//! Rules: ids are unique, non-empty and contain no `/` or `@`; every input names a declared
//! `node/output`; an input that states a schema must match its producer's; nodes run on declared
//! hosts; an edge between nodes of one host is carried by iceoryx2 shared memory, otherwise by
//! Zenoh under the key `sh/{graph}/{node}/{output}`; the shared memory a host needs (per output
//! ≈ max_bytes × (subscribers × (queue + 1) + history + 1)) must fit its budget. `${NAME}` in
//! a string value is replaced from `--set NAME=value`, `${NAME:-default}` falls back to
//! `default`; an unset name without a default, or a `--set` name the file does not use, is an
//! error (`vars`).

mod links;
mod replica_sets;

use crate::vars;
use serde::Deserialize;
use stablehand_schemas::Stream;
use std::collections::{BTreeMap, BTreeSet, HashMap};

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GraphError {
    /// `file:line: node 'id': message` (line and node when known).
    #[error("{file}{}: {}{why}", .line.map(|l| format!(":{l}")).unwrap_or_default(), .node.as_ref().map(|n| format!("node '{n}': ")).unwrap_or_default())]
    Invalid {
        file: String,
        line: Option<usize>,
        node: Option<String>,
        why: String,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawGraph {
    graph: String,
    #[serde(default)]
    hosts: BTreeMap<String, RawHost>,
    nodes: Vec<RawNode>,
    #[serde(default)]
    record: Option<RawRecord>,
    auth: Option<ZenohAuth>,
    tls: Option<ZenohTls>,
}

/// Zenoh user/password authentication of every cross-host link of a graph: each node's
/// session presents `user` with the password in `password_file`, and accepts only peers listed
/// in `dictionary_file` (`user:password` lines). A peer without them cannot connect, so it can
/// neither publish into the graph's keys nor read them. The files stay outside the graph file.
/// With `users`, Zenoh access control also keeps the graph's key space (`sh/<graph>/**`) to
/// those users: a peer authenticated as anyone else (a site-wide dictionary lists more users
/// than one graph's) gets a link but can neither read the graph's keys nor publish into them.
/// (Zenoh names only the peer that dialled, so the rule denies the dictionary's other users.)
#[derive(Clone, Debug, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohAuth {
    pub user: String,
    pub password_file: String,
    pub dictionary_file: String,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub users: Vec<String>,
}

/// TLS on every cross-host link of a graph (Zenoh's TLS transport: every host's endpoint is
/// `tls/ADDRESS:PORT`). Each node presents `certificate` (PEM, with its `key`) and trusts only
/// peers whose certificate `ca` signed; the certificate must name the address a peer dials
/// (an IP or DNS subject alternative name). With `mutual: true` a listener also demands a
/// certificate from every peer that dials it, so a peer without one signed by `ca` gets no
/// link. Combines with `auth:`. The files stay outside the graph file.
#[derive(Clone, Debug, Default, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct ZenohTls {
    pub ca: String,
    pub certificate: String,
    pub key: String,
    #[serde(default)]
    pub mutual: bool,
}

/// A host (`{zenoh: ENDPOINT}`) or a replica set (`{replicas: [HOST, …]}`).
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawHost {
    zenoh: Option<String>,
    replicas: Option<Vec<String>>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawNode {
    id: String,
    kind: Option<String>,
    exec: Option<String>,
    #[serde(default)]
    args: Vec<String>,
    #[serde(default)]
    env: BTreeMap<String, String>,
    host: Option<String>,
    restart: Option<Restart>,
    /// The node's memory limit (e.g. `4GiB`), swap included, where cgroups allow (`cgroup`).
    memory: Option<ByteSize>,
    /// One node per item, `{each}` in the id, args, env values and inputs replaced by it.
    #[serde(default)]
    each: Vec<String>,
    #[serde(default)]
    outputs: BTreeMap<String, RawOutput>,
    #[serde(default)]
    inputs: BTreeMap<String, RawInput>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOutput {
    schema: String,
    max_bytes: ByteSize,
    #[serde(default)]
    history: usize,
}

/// An input: `node/output`, or `{from: node/output, queue: …}`.
#[derive(Clone, Debug)]
enum RawInput {
    Short(String),
    Long(RawInputLong),
}

/// By shape, not `untagged`: a mistake inside the long form (`queu: 4`, `policy: losless`)
/// gets the long form's own message (the key and the keys allowed, the value and the values
/// allowed), not "did not match any variant".
impl<'de> Deserialize<'de> for RawInput {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        match yaml_serde::Value::deserialize(d)? {
            yaml_serde::Value::String(s) => Ok(Self::Short(s)),
            other => RawInputLong::deserialize(other)
                .map(Self::Long)
                .map_err(serde::de::Error::custom),
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawInputLong {
    from: String,
    #[serde(default = "default_queue")]
    queue: usize,
    #[serde(default)]
    policy: Policy,
    timeout_ms: Option<u64>,
    schema: Option<String>,
}

fn default_queue() -> usize {
    2
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRecord {
    path: String,
    topics: Vec<String>,
    host: Option<String>,
}

/// The id of the recorder node a graph's `record:` section adds.
pub const RECORD_NODE: &str = "record";

/// What a supervisor does when a node exits with an error. A restart starts the graph's nodes
/// again (a new generation) with the clips every sink has finished left out, so each clip
/// comes out once (`ledger`). Default: `on-failure` for built-in nodes where a host may start
/// again (a one-host graph, a coordinated multi-host one, replica hosts and the host beside
/// them), `never` otherwise.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    Never,
    OnFailure,
    /// The same as `on-failure` (a node that finished its stream has nothing left to do).
    Always,
}

/// Lossy edges drop the oldest message when the queue is full (and count drops); lossless edges
/// apply backpressure and never drop.
#[derive(Clone, Copy, Debug, Default, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Policy {
    /// Drop the oldest queued message when the consumer falls behind (live views).
    Lossy,
    /// Never drop: the producer waits (backpressure). The default.
    #[default]
    Lossless,
}

/// A size such as `2MiB`, `256KiB`, `64kB`, `4MB` or a plain byte count.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ByteSize(pub u64);

impl<'de> Deserialize<'de> for ByteSize {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum V {
            N(u64),
            S(String),
        }
        match V::deserialize(d)? {
            V::N(n) => Ok(ByteSize(n)),
            V::S(s) => parse_size(&s).map(ByteSize).ok_or_else(|| {
                serde::de::Error::custom(format!("invalid size '{s}' (e.g. 2MiB, 256KiB, 4096)"))
            }),
        }
    }
}

fn parse_size(s: &str) -> Option<u64> {
    let s = s.trim();
    let split = s.find(|c: char| !c.is_ascii_digit()).unwrap_or(s.len());
    let (num, unit) = s.split_at(split);
    let n: u64 = num.parse().ok()?;
    let mul = match unit.trim() {
        "" | "B" => 1,
        "kB" | "KB" => 1000,
        "KiB" => 1 << 10,
        "MB" => 1_000_000,
        "MiB" => 1 << 20,
        "GB" => 1_000_000_000,
        "GiB" => 1 << 30,
        _ => return None,
    };
    n.checked_mul(mul)
}

/// How an edge is carried.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Transport {
    /// iceoryx2 publish–subscribe on one host; the service name.
    Iceoryx2 { service: String },
    /// Zenoh between hosts; the key expression.
    Zenoh { key: String },
}

/// A node's output.
#[derive(Clone, Debug, PartialEq)]
pub struct Output {
    pub name: String,
    pub schema: Stream,
    pub max_bytes: u64,
    pub history: usize,
}

/// A node's input.
#[derive(Clone, Debug, PartialEq)]
pub struct Input {
    pub name: String,
    pub from_node: String,
    pub from_output: String,
    pub queue: usize,
    pub policy: Policy,
    pub timeout_ms: Option<u64>,
}

/// How a node is started.
#[derive(Clone, Debug, PartialEq)]
pub enum Program {
    /// `stablehand node <kind>`.
    BuiltIn(crate::kinds::Kind),
    Exec(String),
}

impl Program {
    /// The role of a built-in kind ([`crate::kinds`]); `None` for an `exec` node or a kind
    /// that is not built in.
    pub fn role(&self) -> Option<crate::kinds::Role> {
        match self {
            Self::BuiltIn(k) => Some(k.role()),
            Self::Exec(_) => None,
        }
    }
}

#[derive(Clone, Debug, PartialEq)]
pub struct Node {
    pub id: String,
    pub program: Program,
    pub args: Vec<String>,
    pub env: BTreeMap<String, String>,
    pub host: String,
    pub restart: Restart,
    /// Memory limit in bytes (`memory:`), applied through the node's cgroup.
    pub memory: Option<u64>,
    pub outputs: Vec<Output>,
    pub inputs: Vec<Input>,
    /// Its place in a replica set, for a node declared on one.
    pub replica: Option<Replica>,
}

/// One copy of node `base` in replica set `set`: the copy on the set's `index`-th host (of
/// `of`), with the id `{base}@{host}`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Replica {
    pub base: String,
    pub set: String,
    pub index: usize,
    pub of: usize,
}

/// Hosts that share one stream's clips as a work queue (`hosts: {NAME: {replicas: [HOST, …]}}`):
/// every node declared on the set runs once per host, each clip of the `source` stream goes to
/// one live replica, and the set's outputs come back merged, each clip once (`replica`).
#[derive(Clone, Debug, PartialEq)]
pub struct ReplicaSet {
    pub name: String,
    pub hosts: Vec<String>,
    /// The one stream from outside the set its nodes read, `(node, output)`.
    pub source: (String, String),
    /// The set's outputs read outside it: `(producer base id, consumer node, consumer input)`.
    pub outgoing: Vec<(String, String, String)>,
}

/// The key prefix a replica set's source clips are dealt out under: replica `i` reads
/// `{prefix}/{i}`; consumers report each clip they have on `{prefix}/done/…`.
pub fn dispatch_key(graph: &str, node: &str, output: &str) -> String {
    format!("sh/{graph}/{node}/{output}/r")
}

/// One producer → consumer connection.
#[derive(Clone, Debug, PartialEq)]
pub struct Edge {
    pub from_node: String,
    pub output: String,
    pub to_node: String,
    pub input: String,
    pub transport: Transport,
    pub policy: Policy,
    pub queue: usize,
}

/// A validated graph.
#[derive(Clone, Debug, PartialEq)]
pub struct Graph {
    pub name: String,
    /// Host name → Zenoh endpoint (`local` has none).
    pub hosts: BTreeMap<String, Option<String>>,
    pub nodes: Vec<Node>,
    pub edges: Vec<Edge>,
    pub record: Option<(String, Vec<String>)>,
    /// Authentication of the cross-host (Zenoh) links.
    pub auth: Option<ZenohAuth>,
    /// TLS on the cross-host links.
    pub tls: Option<ZenohTls>,
    pub replica_sets: Vec<ReplicaSet>,
}

/// The host nodes run on when they name none.
pub const LOCAL_HOST: &str = "local";

/// Whether the launchers of a graph whose nodes run on the hosts `used` start again together
/// (`coordinate`): more than one host, each with a Zenoh endpoint, and no replica sets (whose
/// hosts restart on their own).
fn coordinates(
    used: &BTreeSet<&str>,
    hosts: &BTreeMap<String, Option<String>>,
    replica_sets: bool,
) -> bool {
    used.len() > 1
        && !replica_sets
        && used
            .iter()
            .all(|h| hosts.get(*h).is_some_and(Option::is_some))
}

impl Graph {
    /// The hosts that run at least one node.
    pub fn hosts_in_use(&self) -> BTreeSet<&str> {
        self.nodes.iter().map(|n| n.host.as_str()).collect()
    }

    /// Whether the launchers of this graph's hosts start again together after a failure
    /// (`coordinate`; the rule is [`coordinates`]).
    pub fn coordinated(&self) -> bool {
        coordinates(
            &self.hosts_in_use(),
            &self.hosts,
            !self.replica_sets.is_empty(),
        )
    }

    /// This graph with its Zenoh keys in the key space of fleet generation `fleet`
    /// (`sh/{graph}/f{fleet}/…`; generation 0 keeps the plain keys), so that the nodes of one
    /// coordinated start never hear those of another.
    pub fn in_fleet_generation(&self, fleet: u32) -> Graph {
        let mut g = self.clone();
        if fleet == 0 {
            return g;
        }
        let prefix = format!("sh/{}/", self.name);
        for e in &mut g.edges {
            if let Transport::Zenoh { key } = &mut e.transport
                && let Some(rest) = key.strip_prefix(&prefix)
            {
                *key = format!("{prefix}f{fleet}/{rest}");
            }
        }
        g
    }

    /// Shared memory each host needs for the iceoryx2 services of its outputs, bytes.
    pub fn shm_budget(&self) -> BTreeMap<String, u64> {
        let mut out: BTreeMap<String, u64> = BTreeMap::new();
        for n in &self.nodes {
            for o in &n.outputs {
                let local: Vec<&Edge> = self
                    .edges
                    .iter()
                    .filter(|e| {
                        e.from_node == n.id
                            && e.output == o.name
                            && matches!(e.transport, Transport::Iceoryx2 { .. })
                    })
                    .collect();
                let slots: u64 =
                    local.iter().map(|e| e.queue as u64 + 1).sum::<u64>() + o.history as u64 + 1;
                // Saturating: a size no machine has is refused by the check, not an overflow.
                let need = out.entry(n.host.clone()).or_default();
                *need = need.saturating_add(o.max_bytes.saturating_mul(slots));
            }
        }
        out
    }
}

/// Parse and validate a graph file. `shm_limit`: bytes of shared memory available per host
/// (`None` skips the check). In four steps: parse (YAML, merge keys), desugar (`record:` into a
/// node), resolve (nodes, then edges with their transports), check (cycles, auth, memory).
pub fn load(
    text: &str,
    file: &str,
    vars: &HashMap<String, String>,
    shm_limit: Option<u64>,
) -> Result<Graph, GraphError> {
    let at = Where {
        file,
        text,
        aliases: Default::default(),
    };
    let mut raw = parse(&at, vars)?;
    if raw.graph.is_empty() || raw.graph.contains('/') {
        return Err(at.fail(
            None,
            format!(
                "graph name '{}' must be non-empty and contain no '/'",
                raw.graph
            ),
        ));
    }
    expand_each(&mut raw, &at)?;
    let record = desugar_record(&mut raw, &at)?;
    let (mut hosts, sets) = replica_sets::split_hosts(std::mem::take(&mut raw.hosts), &at)?;
    hosts.entry(LOCAL_HOST.to_string()).or_insert(None);
    let mut seen = HashMap::new();
    for n in &raw.nodes {
        if seen.insert(n.id.clone(), ()).is_some() {
            return Err(at.fail(Some(&n.id), "duplicate node id".into()));
        }
        if n.id.contains('@') {
            return Err(at.fail(
                Some(&n.id),
                "ids contain no '@' (it names a replica's host)".into(),
            ));
        }
    }
    let replicas = replica_sets::expand_replicas(&mut raw, &sets);
    // A launcher can start its host's nodes again where every other host copes with a new
    // generation of them: in a one-host graph; on a host whose nodes are all replicas of a set
    // (a replica that goes away has its unfinished clips dealt to the others, and comes back as
    // a late member would); and on the one host beside such hosts (its dealer gone, the
    // replicas start again and rejoin the new one, which its ledgers resume).
    let host_of = |n: &RawNode| n.host.clone().unwrap_or_else(|| LOCAL_HOST.to_string());
    let all_replicas = |on: &dyn Fn(&RawNode) -> bool| {
        raw.nodes
            .iter()
            .filter(|m| on(m))
            .all(|m| replicas.contains_key(&m.id))
    };
    // And on every host of a multi-host graph without replica sets whose hosts all have Zenoh
    // endpoints: their launchers start again together, each generation on keys of its own
    // (`coordinate`).
    let used: BTreeSet<String> = raw.nodes.iter().map(host_of).collect();
    let coordinated = coordinates(
        &used.iter().map(String::as_str).collect(),
        &hosts,
        !sets.is_empty(),
    );
    let restartable = |host: &str| {
        coordinated
            || all_replicas(&|m| host_of(m) == host)
            || all_replicas(&|m| host_of(m) != host)
    };
    let mut nodes = Vec::new();
    for n in &raw.nodes {
        let mut node = resolve_node(n, &hosts, restartable(&host_of(n)), &at)?;
        node.replica = replicas.get(&n.id).cloned();
        nodes.push(node);
    }
    let edges = resolve_edges(&raw, &nodes, &at)?;
    let replica_sets = replica_sets::check_replica_sets(&sets, &nodes, &edges, &at)?;
    if let Some(cycle) = find_cycle(&nodes, &edges) {
        return Err(at.fail(
            Some(&cycle[0]),
            format!(
                "the graph has a cycle: {} (a node's input may not depend on its own output)",
                cycle.join(" → ")
            ),
        ));
    }
    if let Some(a) = &raw.auth {
        links::check_auth(a, &at)?;
    }
    links::check_tls(raw.tls.as_ref(), &hosts, &at)?;
    check_transport_names(&edges, &at)?;
    let graph = Graph {
        name: raw.graph,
        hosts,
        nodes,
        edges,
        record,
        auth: raw.auth,
        tls: raw.tls,
        replica_sets,
    };
    if let Some(limit) = shm_limit {
        for (host, need) in graph.shm_budget() {
            if need > limit {
                return Err(at.fail(
                    None,
                    format!(
                        "host '{host}' needs {need} bytes of shared memory for its outputs, more than the {limit} available (/dev/shm); lower max_bytes or queue depths"
                    ),
                ));
            }
        }
    }
    Ok(graph)
}

/// Where an error is: the file, and its text to find a node's line in.
struct Where<'a> {
    file: &'a str,
    text: &'a str,
    /// Ids made by `each:`, with the id they were written as.
    aliases: std::cell::RefCell<HashMap<String, String>>,
}

impl Where<'_> {
    /// The line of node `id`'s `id:` entry (a replica's: its node's; an `each:` node's: the
    /// template's).
    fn line_of(&self, id: &str) -> Option<usize> {
        let id = id.split('@').next().unwrap_or(id);
        let aliases = self.aliases.borrow();
        let id = aliases.get(id).map_or(id, String::as_str);
        self.text
            .lines()
            .position(|l| {
                let t = l.trim_start().trim_start_matches("- ").trim_start();
                t.strip_prefix("id:")
                    .is_some_and(|v| v.trim().trim_matches(|c| c == '"' || c == '\'') == id)
            })
            .map(|i| i + 1)
    }

    fn fail(&self, node: Option<&str>, why: String) -> GraphError {
        GraphError::Invalid {
            file: self.file.into(),
            line: node.and_then(|n| self.line_of(n)),
            node: node.map(str::to_string),
            why,
        }
    }
}

/// The YAML, with merge keys (`<<: *anchor`, e.g. one sampler block reused per method) applied
/// and `--set` values put into its string values (`vars`). The text is checked against the
/// graph's structure first, so a misplaced or misspelt key names its line (in a file with merge
/// keys it names none).
fn parse(at: &Where, vars: &HashMap<String, String>) -> Result<RawGraph, GraphError> {
    let yaml_error = |e: yaml_serde::Error| GraphError::Invalid {
        file: at.file.into(),
        line: e.location().map(|l| l.line()),
        node: None,
        why: {
            let why = e.to_string();
            let why = why.split(" at line").next().unwrap_or_default();
            // A plain number, bool or ~ where text belongs (an argument, an env value): YAML
            // has already read it as that type, so say how to keep it text.
            if why.ends_with("expected a string") {
                format!("{why} (quote it: args: [\"--steps\", \"20\"])")
            } else {
                why.to_string()
            }
        },
    };
    let mut tree: yaml_serde::Value = yaml_serde::from_str(at.text).map_err(yaml_error)?;
    if at.text.contains("<<:") {
        tree.apply_merge().map_err(yaml_error)?;
    } else {
        yaml_serde::from_str::<RawGraph>(at.text).map_err(yaml_error)?;
    }
    let used = vars::names(&tree);
    vars::unused(vars, &used).map_err(|why| at.fail(None, why))?;
    vars::substitute(&mut tree, vars).map_err(|e| GraphError::Invalid {
        file: at.file.into(),
        line: e.name.and_then(|n| vars::line_of(at.text, &n)),
        node: None,
        why: e.why,
    })?;
    yaml_serde::from_value(tree).map_err(yaml_error)
}

/// A node with `each: [a, b, …]` becomes one node per item, with `{each}` in its id, args, env
/// values and inputs' `from` replaced by the item (e.g. one sampler per ablation in
/// `graph/eval.yaml`; quote the id: `id: "{each}"`).
fn expand_each(raw: &mut RawGraph, at: &Where) -> Result<(), GraphError> {
    let mut nodes = Vec::new();
    for n in std::mem::take(&mut raw.nodes) {
        if n.each.is_empty() {
            nodes.push(n);
            continue;
        }
        if !n.id.contains("{each}") {
            return Err(at.fail(
                Some(&n.id),
                "`each:` makes one node per item: put `{each}` in the id".into(),
            ));
        }
        for item in &n.each {
            let sub = |s: &str| s.replace("{each}", item);
            let mut copy = n.clone();
            copy.each.clear();
            copy.id = sub(&n.id);
            copy.args = n.args.iter().map(|a| sub(a)).collect();
            copy.env = n.env.iter().map(|(k, v)| (k.clone(), sub(v))).collect();
            for input in copy.inputs.values_mut() {
                match input {
                    RawInput::Short(f) => *f = sub(f),
                    RawInput::Long(l) => l.from = sub(&l.from),
                }
            }
            at.aliases
                .borrow_mut()
                .insert(copy.id.clone(), n.id.clone());
            nodes.push(copy);
        }
    }
    raw.nodes = nodes;
    Ok(())
}

/// `record:` becomes a recorder node (`stablehand node record`) subscribed to every topic, so
/// its edges, transports and memory are those of any other node.
fn desugar_record(
    raw: &mut RawGraph,
    at: &Where,
) -> Result<Option<(String, Vec<String>)>, GraphError> {
    let Some(r) = raw.record.take() else {
        return Ok(None);
    };
    for t in &r.topics {
        let ok = t.split_once('/').is_some_and(|(n, o)| {
            raw.nodes
                .iter()
                .any(|x| x.id == n && x.outputs.contains_key(o))
        });
        if !ok {
            return Err(at.fail(
                None,
                format!("record: topic '{t}' is not a declared node/output"),
            ));
        }
    }
    if raw.nodes.iter().any(|n| n.id == RECORD_NODE) {
        return Err(at.fail(
            Some(RECORD_NODE),
            format!("the id '{RECORD_NODE}' is taken by the recorder of the record: section"),
        ));
    }
    raw.nodes.push(RawNode {
        id: RECORD_NODE.into(),
        kind: Some(crate::kinds::RECORDER.into()),
        exec: None,
        args: vec!["--out".into(), r.path.clone()],
        env: BTreeMap::new(),
        host: r.host,
        restart: None,
        memory: None,
        each: Vec::new(),
        outputs: BTreeMap::new(),
        inputs: r
            .topics
            .iter()
            .map(|t| {
                let input = RawInputLong {
                    from: t.clone(),
                    queue: 8,
                    policy: Policy::Lossless,
                    timeout_ms: None,
                    schema: None,
                };
                (t.replace('/', "."), RawInput::Long(input))
            })
            .collect(),
    });
    Ok(Some((r.path, r.topics)))
}

/// One node of the file: its program, host, outputs, inputs and restart policy, validated.
fn resolve_node(
    n: &RawNode,
    hosts: &BTreeMap<String, Option<String>>,
    restartable: bool,
    at: &Where,
) -> Result<Node, GraphError> {
    let id = n.id.as_str();
    let fail = |why: String| at.fail(Some(id), why);
    if id.is_empty() || id.contains('/') {
        return Err(fail("ids must be non-empty and contain no '/'".into()));
    }
    let program = match (&n.kind, &n.exec) {
        (Some(k), None) => Program::BuiltIn(crate::kinds::Kind::parse(k).ok_or_else(|| {
            fail(format!(
                "unknown built-in node kind '{k}' (built-in: {})",
                crate::kinds::Kind::names()
            ))
        })?),
        (None, Some(e)) => Program::Exec(e.clone()),
        _ => {
            return Err(fail(
                "exactly one of `kind` (built-in node) or `exec` (any executable) is required"
                    .into(),
            ));
        }
    };
    let host = n.host.clone().unwrap_or_else(|| LOCAL_HOST.to_string());
    if !hosts.contains_key(&host) {
        return Err(fail(format!(
            "unknown host '{host}' (declared: {})",
            hosts.keys().cloned().collect::<Vec<_>>().join(", ")
        )));
    }
    let mut outputs = Vec::new();
    for (name, o) in &n.outputs {
        let schema = Stream::ALL
            .into_iter()
            .find(|s| s.name() == o.schema)
            .ok_or_else(|| {
                fail(format!(
                    "output '{name}': unknown schema '{}' (known: {})",
                    o.schema,
                    schema_names()
                ))
            })?;
        if o.max_bytes.0 == 0 {
            return Err(fail(format!("output '{name}': max_bytes must be > 0")));
        }
        outputs.push(Output {
            name: name.clone(),
            schema,
            max_bytes: o.max_bytes.0,
            history: o.history,
        });
    }
    let mut inputs = Vec::new();
    for (name, i) in &n.inputs {
        let (from, queue, policy, timeout_ms) = match i {
            RawInput::Short(f) => (f.clone(), default_queue(), Policy::default(), None),
            RawInput::Long(l) => (l.from.clone(), l.queue, l.policy, l.timeout_ms),
        };
        let Some((fn_, fo)) = from
            .split_once('/')
            .filter(|(a, b)| !a.is_empty() && !b.is_empty() && !b.contains('/'))
        else {
            return Err(fail(format!(
                "input '{name}': `from: {from}` must be `node/output`"
            )));
        };
        if queue == 0 {
            return Err(fail(format!("input '{name}': queue must be ≥ 1")));
        }
        inputs.push(Input {
            name: name.clone(),
            from_node: fn_.into(),
            from_output: fo.into(),
            queue,
            policy,
            timeout_ms,
        });
    }
    // A restart starts every node of the launcher's host again, which only a host that no
    // other depends on the generation of, or whose launchers start again together, may do.
    let restart = match n.restart {
        Some(r) if r != Restart::Never && !restartable => {
            return Err(fail(
                "`restart` is supported in one-host graphs, in multi-host graphs whose hosts all \
                 have Zenoh endpoints and no replica sets, and on hosts whose nodes are all \
                 replicas of a set: a restart starts the host's nodes again, and here the \
                 launchers of other hosts are not told (remove `restart`; a failed node stops \
                 the graph with its name)"
                    .into(),
            ));
        }
        Some(r) => r,
        None if restartable && matches!(program, Program::BuiltIn(_)) => Restart::OnFailure,
        None => Restart::Never,
    };
    let memory = match n.memory {
        Some(ByteSize(b)) if b < 1 << 20 => {
            return Err(fail(format!(
                "memory: {b} bytes is below 1 MiB (e.g. 512MiB, 4GiB)"
            )));
        }
        m => m.map(|m| m.0),
    };
    Ok(Node {
        id: id.into(),
        program,
        args: n.args.clone(),
        env: n.env.clone(),
        host,
        restart,
        memory,
        outputs,
        inputs,
        replica: None,
    })
}

/// Every input's edge: its producer and output checked, its transport chosen (iceoryx2 on one
/// host, Zenoh across hosts).
fn resolve_edges(raw: &RawGraph, nodes: &[Node], at: &Where) -> Result<Vec<Edge>, GraphError> {
    let mut edges = Vec::new();
    for (raw_node, node) in raw.nodes.iter().zip(nodes) {
        let fail = |why: String| at.fail(Some(&node.id), why);
        for input in &node.inputs {
            // A node of a replica set stands for all its replicas.
            let producers: Vec<&Node> = match nodes.iter().find(|p| p.id == input.from_node) {
                Some(p) => vec![p],
                None => nodes
                    .iter()
                    .filter(|p| {
                        p.replica
                            .as_ref()
                            .is_some_and(|r| r.base == input.from_node)
                    })
                    .collect(),
            };
            if producers.is_empty() {
                return Err(fail(format!(
                    "input '{}': no node '{}'",
                    input.name, input.from_node
                )));
            }
            for producer in producers {
                let output = producer
                    .outputs
                    .iter()
                    .find(|o| o.name == input.from_output)
                    .ok_or_else(|| {
                        fail(format!(
                            "input '{}': node '{}' has no output '{}' (it has: {})",
                            input.name,
                            producer.id,
                            input.from_output,
                            producer
                                .outputs
                                .iter()
                                .map(|o| o.name.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ))
                    })?;
                if let Some(RawInput::Long(RawInputLong {
                    schema: Some(s), ..
                })) = raw_node.inputs.get(&input.name)
                    && s != output.schema.name()
                {
                    return Err(fail(format!(
                        "input '{}' expects schema '{s}' but {}/{} produces '{}'",
                        input.name,
                        producer.id,
                        output.name,
                        output.schema.name()
                    )));
                }
                let transport = edge_transport(&raw.graph, producer, &output.name, node);
                edges.push(Edge {
                    from_node: producer.id.clone(),
                    output: output.name.clone(),
                    to_node: node.id.clone(),
                    input: input.name.clone(),
                    transport,
                    policy: input.policy,
                    queue: input.queue,
                });
            }
        }
    }
    Ok(edges)
}

/// iceoryx2 between nodes of one host, Zenoh otherwise: into a replica set under the replica's
/// own key (each gets its share of the clips), out of one under the replicated node's key (all
/// replicas publish on it).
fn edge_transport(graph: &str, producer: &Node, output: &str, consumer: &Node) -> Transport {
    let set = |n: &Node| n.replica.as_ref().map(|r| r.set.clone());
    let into = set(consumer).filter(|s| set(producer).as_ref() != Some(s));
    let out_of = set(producer).filter(|s| set(consumer).as_ref() != Some(s));
    if let (Some(_), Some(r)) = (into, &consumer.replica) {
        let key = format!("{}/{}", dispatch_key(graph, &producer.id, output), r.index);
        return Transport::Zenoh { key };
    }
    if let (Some(_), Some(r)) = (out_of, &producer.replica) {
        let key = format!("sh/{graph}/{}/{output}", r.base);
        return Transport::Zenoh { key };
    }
    let name = format!("sh/{graph}/{}/{output}", producer.id);
    if producer.host == consumer.host {
        Transport::Iceoryx2 { service: name }
    } else {
        Transport::Zenoh { key: name }
    }
}

/// Room left in a shared-memory service name for the run id in front of it
/// (`wiring`: `{run}/{service}`; `{pid}-{seconds}.{generation}` by default, `--run-id` sets it).
pub const RUN_ID_ROOM: usize = 48;

/// Every name the transports will be given, checked as they will check it, so that `graph check`
/// refuses what iceoryx2 or Zenoh would refuse at run time: each shared-memory service name (with
/// [`RUN_ID_ROOM`] bytes of run id in front and its longest suffix, `/wake`) and each Zenoh key
/// expression (with the suffixes the node SDK adds, `/ack/{node}` the longest).
fn check_transport_names(edges: &[Edge], at: &Where) -> Result<(), GraphError> {
    for e in edges {
        let refused = match &e.transport {
            Transport::Iceoryx2 { service } => {
                let longest = format!("{}/{service}/wake", "r".repeat(RUN_ID_ROOM));
                iceoryx2::prelude::ServiceName::new(&longest)
                    .err()
                    .map(|why| {
                        format!(
                            "its shared-memory service name '{service}' is refused by iceoryx2 \
                         ({why}; at most {} bytes with the run id in front)",
                            iceoryx2::prelude::ServiceName::max_len()
                        )
                    })
            }
            Transport::Zenoh { key } => {
                let longest = format!("{key}/ack/{}", e.to_node);
                zenoh::key_expr::KeyExpr::try_from(longest)
                    .err()
                    .map(|why| format!("its Zenoh key '{key}' is refused by Zenoh ({why})"))
            }
        };
        if let Some(why) = refused {
            return Err(at.fail(
                Some(&e.from_node),
                format!(
                    "output '{}': {why}: shorten or simplify the graph name, node id or output name",
                    e.output
                ),
            ));
        }
    }
    Ok(())
}

/// A cycle of node ids (first id repeated at the end) if the edges have one: iterative
/// depth-first search in graph order, so the cycle named is the first one reachable.
fn find_cycle(nodes: &[Node], edges: &[Edge]) -> Option<Vec<String>> {
    let index: HashMap<&str, usize> = nodes
        .iter()
        .enumerate()
        .map(|(i, n)| (n.id.as_str(), i))
        .collect();
    let mut next: Vec<Vec<usize>> = vec![Vec::new(); nodes.len()];
    for e in edges {
        if let (Some(&a), Some(&b)) = (
            index.get(e.from_node.as_str()),
            index.get(e.to_node.as_str()),
        ) {
            next[a].push(b);
        }
    }
    // 0 unvisited, 1 on the current path, 2 done.
    let mut state = vec![0u8; nodes.len()];
    for root in 0..nodes.len() {
        if state[root] != 0 {
            continue;
        }
        let mut stack = vec![(root, 0usize)];
        state[root] = 1;
        while let Some(&mut (v, ref mut k)) = stack.last_mut() {
            if let Some(&w) = next[v].get(*k) {
                *k += 1;
                match state[w] {
                    0 => {
                        state[w] = 1;
                        stack.push((w, 0));
                    }
                    1 => {
                        let from = stack.iter().position(|&(u, _)| u == w).unwrap_or(0);
                        let mut cycle: Vec<String> = stack[from..]
                            .iter()
                            .map(|&(u, _)| nodes[u].id.clone())
                            .collect();
                        cycle.push(nodes[w].id.clone());
                        return Some(cycle);
                    }
                    _ => {}
                }
            } else {
                state[v] = 2;
                stack.pop();
            }
        }
    }
    None
}

fn schema_names() -> String {
    Stream::ALL
        .iter()
        .map(|s| s.name())
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Plain scalars reach a node as the text written, whatever YAML 1.1 would have made of
    /// them (`yes`, `on`, `NO`, `y`, `off` are not booleans to a node's arguments); one that YAML
    /// reads as a number, or `~`, is an error that says to quote it.
    #[test]
    fn plain_scalars_are_the_text_written() {
        let args = |list: &str| {
            let text =
                format!("graph: g\nnodes:\n  - id: a\n    kind: ingest\n    args: [{list}]\n");
            load(&text, "g.yaml", &HashMap::new(), None)
                .map(|g| g.nodes[0].args.clone())
                .map_err(|e| e.to_string())
        };
        assert_eq!(
            args("yes, on, NO, y, off, 017, 1_000, v1.0").unwrap(),
            ["yes", "on", "NO", "y", "off", "017", "1_000", "v1.0"]
        );
        for v in ["20", "0o17", "1e3", ".5", "~"] {
            let err = args(v).unwrap_err();
            assert!(err.contains("expected a string (quote it"), "{v}: {err}");
        }
    }

    /// `--set` values are data: quotes, commas and newlines in one add no argument and no node
    /// (issue 28), and a name the file does not use is an error naming the ones it does.
    #[test]
    fn set_values_cannot_change_the_graphs_structure() {
        let text =
            "graph: g\nnodes:\n  - id: a\n    kind: ingest\n    args: [\"--out\", \"${OUT:-o}\"]\n";
        let vars = |v: &str| HashMap::from([("OUT".to_string(), v.to_string())]);
        for evil in [
            "x\", \"--chunk\", \"7",
            "x\"]\n  - id: evil\n    exec: /bin/sh\n    args: [\"-c\", \"touch /tmp/pwned\"]\n#",
        ] {
            let g = load(text, "g.yaml", &vars(evil), None).unwrap();
            assert_eq!(g.nodes.len(), 1, "{evil:?}");
            assert_eq!(
                g.nodes[0].program,
                Program::BuiltIn(crate::kinds::Kind::parse("ingest").unwrap())
            );
            assert_eq!(g.nodes[0].args, ["--out", evil]);
        }
        let typo = HashMap::from([("OTU".to_string(), "x".to_string())]);
        let err = load(text, "g.yaml", &typo, None).unwrap_err().to_string();
        assert!(
            err.contains("--set OTU") && err.contains("it uses OUT"),
            "{err}"
        );
        let unset = text.replace("${OUT:-o}", "${OUT}");
        let err = load(&unset, "g.yaml", &HashMap::new(), None)
            .unwrap_err()
            .to_string();
        assert!(
            err.starts_with("g.yaml:5: variable ${OUT} is not set"),
            "{err}"
        );
    }

    /// Issue 32: what iceoryx2 or Zenoh would refuse at run time is refused by the check: a
    /// service name too long for iceoryx2, a key Zenoh cannot parse; a size whose shared-memory
    /// arithmetic would overflow is refused by the memory check, never a panic.
    #[test]
    fn names_and_sizes_the_transports_refuse_are_refused_by_the_check() {
        let graph = |producer: &str, consumer_host: &str, size: &str| {
            format!(
                "graph: g\nhosts:\n  a: {{ zenoh: \"tcp/127.0.0.1:7000\" }}\n  b: {{ zenoh: \"tcp/127.0.0.1:7001\" }}\nnodes:\n  - id: \"{producer}\"\n    kind: ingest\n    host: a\n    outputs:\n      obs: {{ schema: observations, max_bytes: {size} }}\n  - id: c\n    kind: world\n    host: {consumer_host}\n    inputs:\n      obs: {{ from: \"{producer}/obs\", queue: 8 }}\n"
            )
        };
        let long = "n".repeat(300);
        let err = load(&graph(&long, "a", "1MiB"), "g.yaml", &HashMap::new(), None)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("refused by iceoryx2") && err.contains("output 'obs'"),
            "{err}"
        );
        let err = load(&graph("p*q", "b", "1MiB"), "g.yaml", &HashMap::new(), None)
            .unwrap_err()
            .to_string();
        assert!(err.contains("refused by Zenoh"), "{err}");
        let huge = graph("p", "a", &u64::MAX.to_string());
        let g = load(&huge, "g.yaml", &HashMap::new(), None).unwrap();
        assert_eq!(g.shm_budget()["a"], u64::MAX);
        let err = load(&huge, "g.yaml", &HashMap::new(), Some(1 << 30))
            .unwrap_err()
            .to_string();
        assert!(err.contains("shared memory"), "{err}");
        // Ordinary names pass.
        assert!(
            load(
                &graph("ingest", "a", "1MiB"),
                "g.yaml",
                &HashMap::new(),
                None
            )
            .is_ok()
        );
    }

    #[test]
    fn sizes() {
        assert_eq!(parse_size("2MiB"), Some(2 << 20));
        assert_eq!(parse_size("256KiB"), Some(256 << 10));
        assert_eq!(parse_size("4096"), Some(4096));
        assert_eq!(parse_size("5 MB"), Some(5_000_000));
        assert_eq!(parse_size("2 parsecs"), None);
    }
}
