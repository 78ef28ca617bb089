//! What one node needs to know to join its graph: its id, the run id, and for every output and
//! input the transport that carries it with every limit spelled out. The launcher derives it
//! from the graph file and hands it to the node as JSON in `STABLEHAND_WIRING`; a node in any
//! language reads that variable (documented in `graph/README.md`).
//!
//! iceoryx2 service names carry the run id (`{run}/sh/{graph}/{node}/{output}`), so concurrent
//! runs of one graph on one host stay apart; Zenoh keys do not (every host's launcher must agree
//! on them). Zenoh endpoints are explicit (no scouting): the `n`-th node of a host that publishes across
//! hosts listens on the host's endpoint with the port raised by `n`; a consumer connects to the
//! endpoints of the producers it reads from.

use crate::shm::EdgeConfig;
use crate::spec::{Edge, Graph, Policy, Transport, dispatch_key};
use serde::{Deserialize, Serialize};

/// Environment variable holding a node's wiring as JSON.
pub const WIRING_ENV: &str = "STABLEHAND_WIRING";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wiring {
    pub graph: String,
    pub node: String,
    pub run_id: String,
    /// Zenoh endpoints of this node's session; `None` when it has no cross-host edge.
    pub zenoh: Option<ZenohPeer>,
    pub outputs: Vec<OutputWire>,
    pub inputs: Vec<InputWire>,
    /// The control stream's Arrow schema (end of clip, end of stream), as `arrow_schema_hex`.
    #[serde(default)]
    pub control_schema_hex: String,
}

#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct ZenohPeer {
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// User/password authentication of every link (`auth:` in the graph file).
    #[serde(default)]
    pub auth: Option<crate::spec::ZenohAuth>,
    /// TLS on every link (`tls:` in the graph file).
    #[serde(default)]
    pub tls: Option<crate::spec::ZenohTls>,
    /// The key space that access control keeps to `auth.users`, `sh/<graph>/**`; empty for a
    /// session outside any graph (a tap, a benchmark).
    #[serde(default)]
    pub key_space: String,
}

/// A remote (Zenoh) side of an edge.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ZenohEdge {
    pub key: String,
    /// Subscribers the publisher waits for before its first message.
    pub subscribers: usize,
    pub queue: usize,
    pub lossless: bool,
}

/// An output whose clips are dealt out to a replica set (see `replica`).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dispatch {
    /// Key prefix: replica `i` reads `{key}/{i}`; consumers report clips on `{key}/done/…`.
    pub key: String,
    /// The set's hosts, by replica index.
    pub hosts: Vec<String>,
    /// Subscribers of each replica: it is live while all of them are.
    pub subscribers: usize,
    /// Inputs outside the set that read its outputs, `(producer base id, "node/input")`: a clip
    /// is done once each has it (or its producer skipped it).
    pub outgoing: Vec<(String, String)>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OutputWire {
    pub name: String,
    pub schema: String,
    /// The stream's Arrow schema (with its metadata) as an empty Arrow IPC stream, hex: what a
    /// node in another language builds its batches with (the contract, never copied by hand).
    #[serde(default)]
    pub arrow_schema_hex: String,
    /// The contract's value checks of the stream's columns (`finite`, `unit`, `non_negative`),
    /// by column: a node in another language refuses a bad row before sending it.
    #[serde(default)]
    pub checks: std::collections::BTreeMap<String, String>,
    pub max_bytes: usize,
    /// Consumers on this host, through iceoryx2.
    pub shm: Option<EdgeConfig>,
    /// Consumers on other hosts, through Zenoh.
    pub zenoh: Option<ZenohEdge>,
    /// A replica set reading this output: its clips are dealt out, each to one live replica.
    #[serde(default)]
    pub dispatch: Option<Dispatch>,
    /// For an output of a replica: its index, sent with every message (consumers merge the
    /// replicas' streams by it).
    #[serde(default)]
    pub replica: Option<u32>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Link {
    Shm(EdgeConfig),
    Zenoh(ZenohEdge),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct InputWire {
    pub name: String,
    /// `node/output` it reads.
    pub from: String,
    pub schema: String,
    pub link: Link,
    pub lossless: bool,
    pub timeout_ms: Option<u64>,
    /// This consumer's index among the producer's local subscribers (its acknowledgement id).
    pub ack_index: usize,
    /// An input of a replica that reads the set's dealt-out clips: the dispatcher's key prefix
    /// (clips the node skips are reported there).
    #[serde(default)]
    pub dispatch: Option<String>,
    /// An input merged from every replica of a set: the key each clip received is reported on
    /// (`{prefix}/done/{node}/{input}`).
    #[serde(default)]
    pub merge: Option<String>,
}

/// The nodes of `host` that publish across hosts, in graph order: the n-th listens on the
/// host's port + n.
fn cross_host_publishers<'a>(graph: &'a Graph, host: &str) -> Vec<&'a str> {
    graph
        .nodes
        .iter()
        .filter(|m| m.host == host)
        .filter(|m| {
            graph
                .edges
                .iter()
                .any(|e| e.from_node == m.id && matches!(e.transport, Transport::Zenoh { .. }))
        })
        .map(|m| m.id.as_str())
        .collect()
}

/// The host's endpoint with its port moved on by `by`.
fn endpoint_at(graph: &Graph, host: &str, by: usize) -> Option<String> {
    let base = graph.hosts.get(host)?.as_ref()?;
    let (head, port) = base.rsplit_once(':')?;
    let port: u32 = port.parse().ok()?;
    Some(format!("{head}:{}", port + by as u32))
}

/// The listen endpoint of `node` when it publishes across hosts.
fn listen_endpoint(graph: &Graph, node: &str) -> Option<String> {
    let n = graph.nodes.iter().find(|n| n.id == node)?;
    let index = cross_host_publishers(graph, &n.host)
        .iter()
        .position(|m| *m == node)?;
    endpoint_at(graph, &n.host, index)
}

/// The listen endpoint of `host`'s launcher in a coordinated graph: the port after its
/// publishing nodes' ports.
pub fn launcher_endpoint(graph: &Graph, host: &str) -> Option<String> {
    endpoint_at(graph, host, cross_host_publishers(graph, host).len())
}

fn edges_of<'a>(graph: &'a Graph, node: &'a str, output: &'a str) -> Vec<&'a Edge> {
    graph
        .edges
        .iter()
        .filter(|e| e.from_node == node && e.output == output)
        .collect()
}

/// Whether `e` carries dealt-out clips into a replica set.
fn is_dispatch(graph: &Graph, e: &Edge) -> bool {
    let set = |id: &str| {
        let n = graph.nodes.iter().find(|n| n.id == id)?;
        n.replica.as_ref().map(|r| r.set.as_str())
    };
    set(&e.to_node).is_some() && set(&e.to_node) != set(&e.from_node)
}

/// The replica set `node` (outside it) deals `output` out to, as its [`Dispatch`].
fn dispatch_of(graph: &Graph, node: &str, output: &str) -> Option<Dispatch> {
    let set = graph
        .replica_sets
        .iter()
        .find(|s| s.source == (node.to_string(), output.to_string()))?;
    let first = edges_of(graph, node, output)
        .into_iter()
        .filter(|e| is_dispatch(graph, e))
        .filter_map(|e| graph.nodes.iter().find(|n| n.id == e.to_node))
        .filter_map(|n| n.replica.as_ref())
        .filter(|r| r.index == 0)
        .count();
    Some(Dispatch {
        key: dispatch_key(&graph.name, node, output),
        hosts: set.hosts.clone(),
        subscribers: first,
        outgoing: set
            .outgoing
            .iter()
            .map(|(p, n, i)| (p.clone(), format!("{n}/{i}")))
            .collect(),
    })
}

/// The iceoryx2 and Zenoh sides of one output, as both ends derive them (edges into a replica
/// set left out: they are its [`Dispatch`]).
fn output_links(
    run_id: &str,
    graph: &Graph,
    node: &str,
    output: &str,
) -> (Option<EdgeConfig>, Option<ZenohEdge>) {
    let Some(out) = graph
        .nodes
        .iter()
        .find(|n| n.id == node)
        .and_then(|n| n.outputs.iter().find(|o| o.name == output))
    else {
        return (None, None);
    };
    let edges = edges_of(graph, node, output);
    let (local, remote): (Vec<&Edge>, Vec<&Edge>) = edges
        .into_iter()
        .filter(|e| !is_dispatch(graph, e))
        .partition(|e| matches!(e.transport, Transport::Iceoryx2 { .. }));
    let lossless = |es: &[&Edge]| es.iter().any(|e| e.policy == Policy::Lossless);
    let queue = |es: &[&Edge]| es.iter().map(|e| e.queue).max().unwrap_or(1).max(1);
    let shm = local.first().map(|e| {
        let Transport::Iceoryx2 { service } = &e.transport else {
            unreachable!("partitioned on the transport")
        };
        EdgeConfig {
            // Per run: two runs of one graph on a host never share a service.
            service: format!("{run_id}/{service}"),
            max_bytes: out.max_bytes as usize,
            max_subscribers: local.len(),
            queue: queue(&local),
            history: out.history,
            // A consumer may hold every queued message of a clip plus the one it works on.
            max_borrowed: queue(&local) + 2,
            lossless: lossless(&local),
        }
    });
    let zenoh = remote.first().map(|e| {
        let Transport::Zenoh { key } = &e.transport else {
            unreachable!("partitioned on the transport")
        };
        ZenohEdge {
            key: key.clone(),
            subscribers: remote.len(),
            queue: queue(&remote),
            lossless: lossless(&remote),
        }
    });
    (shm, zenoh)
}

/// `stream`'s schema as an empty Arrow IPC stream, hex-encoded.
fn schema_hex(stream: stablehand_schemas::Stream) -> String {
    let empty = arrow_array::RecordBatch::new_empty(stream.schema());
    stablehand_schemas::ipc::encode_stream(&[empty])
        .map(|b| b.iter().map(|x| format!("{x:02x}")).collect())
        .unwrap_or_default()
}

impl Wiring {
    /// The wiring of node `id` of `graph`; `None` when the graph has no such node.
    pub fn for_node(graph: &Graph, id: &str, run_id: &str) -> Option<Wiring> {
        let node = graph.nodes.iter().find(|n| n.id == id)?;
        let outputs = node
            .outputs
            .iter()
            .map(|o| {
                let (shm, zenoh) = output_links(run_id, graph, id, &o.name);
                OutputWire {
                    name: o.name.clone(),
                    schema: o.schema.name().to_string(),
                    arrow_schema_hex: schema_hex(o.schema),
                    checks: o
                        .schema
                        .describe()
                        .into_iter()
                        .filter(|c| !c.check.is_empty())
                        .map(|c| (c.name.to_string(), c.check.to_string()))
                        .collect(),
                    max_bytes: o.max_bytes as usize,
                    shm,
                    zenoh,
                    dispatch: dispatch_of(graph, id, &o.name),
                    replica: node.replica.as_ref().map(|r| r.index as u32),
                }
            })
            .collect::<Vec<_>>();
        let mut connect = Vec::new();
        let mut dial = |node: &str| {
            if let Some(ep) = listen_endpoint(graph, node)
                && !connect.contains(&ep)
            {
                connect.push(ep);
            }
        };
        let mut inputs: Vec<InputWire> = Vec::new();
        for e in graph.edges.iter().filter(|e| e.to_node == id) {
            if matches!(e.transport, Transport::Zenoh { .. }) {
                dial(&e.from_node);
            }
            // An input from a replica set has an edge from every replica and one wire.
            if inputs.iter().any(|i| i.name == e.input) {
                continue;
            }
            let producer = graph.nodes.iter().find(|n| n.id == e.from_node)?;
            let (shm, zenoh) = output_links(run_id, graph, &e.from_node, &e.output);
            let (mut dispatch, mut merge) = (None, None);
            let link = match &e.transport {
                Transport::Iceoryx2 { .. } => Link::Shm(shm?),
                Transport::Zenoh { key } if is_dispatch(graph, e) => {
                    let d = dispatch_of(graph, &e.from_node, &e.output)?;
                    dispatch = Some(d.key);
                    Link::Zenoh(ZenohEdge {
                        key: key.clone(),
                        subscribers: d.subscribers,
                        queue: e.queue.max(4),
                        lossless: true,
                    })
                }
                Transport::Zenoh { .. } => Link::Zenoh(zenoh?),
            };
            let mut from = format!("{}/{}", e.from_node, e.output);
            if let Some(r) = &producer.replica
                && node.replica.as_ref().is_none_or(|c| c.set != r.set)
            {
                // Merged from every replica; each clip received is reported to the dispatcher.
                let set = graph.replica_sets.iter().find(|s| s.name == r.set)?;
                merge = Some(format!(
                    "{}/done/{id}/{}",
                    dispatch_key(&graph.name, &set.source.0, &set.source.1),
                    e.input
                ));
                dial(&set.source.0);
                from = format!("{}/{}", r.base, e.output);
            }
            let input = node.inputs.iter().find(|i| i.name == e.input)?;
            let schema = graph
                .nodes
                .iter()
                .find(|n| n.id == e.from_node)?
                .outputs
                .iter()
                .find(|o| o.name == e.output)?
                .schema;
            let ack_index = edges_of(graph, &e.from_node, &e.output)
                .into_iter()
                .filter(|x| x.transport == e.transport)
                .position(|x| x.to_node == e.to_node && x.input == e.input)
                .unwrap_or(0);
            inputs.push(InputWire {
                ack_index,
                name: e.input.clone(),
                from,
                schema: schema.name().to_string(),
                link,
                lossless: e.policy == Policy::Lossless,
                timeout_ms: input.timeout_ms,
                dispatch,
                merge,
            });
        }
        let listen: Vec<String> = listen_endpoint(graph, id).into_iter().collect();
        let zenoh = (!listen.is_empty() || !connect.is_empty()).then_some(ZenohPeer {
            listen,
            connect,
            auth: graph.auth.clone(),
            tls: graph.tls.clone(),
            key_space: format!("sh/{}/**", graph.name),
        });
        Some(Wiring {
            graph: graph.name.clone(),
            node: id.to_string(),
            run_id: run_id.to_string(),
            zenoh,
            outputs,
            inputs,
            control_schema_hex: schema_hex(stablehand_schemas::Stream::Control),
        })
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("wiring is plain data")
    }

    /// Read the wiring the launcher passed in `STABLEHAND_WIRING`.
    pub fn from_env() -> Result<Wiring, String> {
        let text = std::env::var(WIRING_ENV).map_err(|_| {
            format!(
                "{WIRING_ENV} is not set: built-in nodes are started by `stablehand run GRAPH.yaml`"
            )
        })?;
        serde_json::from_str(&text).map_err(|e| format!("{WIRING_ENV} is not valid wiring: {e}"))
    }
}
