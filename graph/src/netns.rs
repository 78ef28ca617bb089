//! Hosts on one machine: Linux network namespaces joined by a veth pair ([`Link`]) or by a
//! bridge ([`Lan`]), for tests and benchmarks whose bytes must really cross a network link (not
//! loopback). Needs root and
//! iproute2's `ip`; everything made is removed on drop.

use std::process::Command;

/// One end of the link: the namespace it lives in (`None`: the caller's own) and its address.
#[derive(Clone, Debug)]
pub struct End {
    pub ns: Option<String>,
    pub dev: String,
    pub addr: String,
}

/// A veth pair whose two ends live in different network namespaces.
#[derive(Debug)]
pub struct Link {
    pub ends: [End; 2],
}

#[derive(Debug, thiserror::Error)]
#[error("cannot set up network namespaces (root and iproute2 are required): `ip {args}`: {why}")]
pub struct NetnsError {
    pub args: String,
    pub why: String,
}

fn ip(args: &[&str]) -> Result<(), NetnsError> {
    let fail = |why: String| NetnsError {
        args: args.join(" "),
        why,
    };
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| fail(e.to_string()))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(fail(
            String::from_utf8_lossy(&out.stderr).trim().to_string(),
        ))
    }
}

impl Link {
    /// Two new namespaces `{tag}A`, `{tag}B` joined by a veth pair.
    pub fn between_new_namespaces(tag: &str) -> Result<Link, NetnsError> {
        Self::make(tag, [Some(format!("{tag}A")), Some(format!("{tag}B"))])
    }

    /// One new namespace `{tag}B` joined to the caller's own namespace.
    pub fn to_new_namespace(tag: &str) -> Result<Link, NetnsError> {
        Self::make(tag, [None, Some(format!("{tag}B"))])
    }

    fn make(tag: &str, ns: [Option<String>; 2]) -> Result<Link, NetnsError> {
        let net = subnet(tag);
        let end = |i: usize| End {
            ns: ns[i].clone(),
            dev: format!("{tag}{}", ["a", "b"][i]),
            addr: format!("10.77.{net}.{}", i + 1),
        };
        // Built first so that a failure half-way removes whatever was made.
        let link = Link {
            ends: [end(0), end(1)],
        };
        for ns in link.ends.iter().filter_map(|e| e.ns.as_deref()) {
            ip(&["netns", "add", ns])?;
        }
        let [a, b] = &link.ends;
        ip(&[
            "link", "add", &a.dev, "type", "veth", "peer", "name", &b.dev,
        ])?;
        for e in &link.ends {
            let mut dev: Vec<&str> = vec![];
            if let Some(ns) = &e.ns {
                ip(&["link", "set", &e.dev, "netns", ns])?;
                dev = vec!["-n", ns];
            }
            let cidr = format!("{}/24", e.addr);
            ip(&[&dev[..], &["addr", "add", &cidr, "dev", &e.dev]].concat())?;
            ip(&[&dev[..], &["link", "set", &e.dev, "up"]].concat())?;
            if e.ns.is_some() {
                ip(&[&dev[..], &["link", "set", "lo", "up"]].concat())?;
            }
        }
        Ok(link)
    }

    /// A command for `program` run inside end `i`'s namespace.
    pub fn command(&self, i: usize, program: impl AsRef<std::ffi::OsStr>) -> Command {
        self.ends[i].command(program)
    }

    /// Bytes received so far on end `i`'s device.
    pub fn rx_bytes(&self, i: usize) -> u64 {
        self.ends[i].rx_bytes()
    }
}

impl End {
    /// A command for `program` run inside this end's namespace.
    pub fn command(&self, program: impl AsRef<std::ffi::OsStr>) -> Command {
        match &self.ns {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(program);
                c
            }
            None => Command::new(program),
        }
    }

    /// Bytes received so far on this end's device.
    pub fn rx_bytes(&self) -> u64 {
        let path = format!("/sys/class/net/{}/statistics/rx_bytes", self.dev);
        let out = self.command("cat").arg(path).output();
        out.ok()
            .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse().ok())
            .unwrap_or(0)
    }
}

/// A /24 picked from the tag, so concurrent networks of different tags rarely share one.
fn subnet(tag: &str) -> u32 {
    tag.bytes().fold(7u32, |h, b| h.wrapping_mul(31) ^ b as u32) % 250 + 1
}

/// Hosts on one network: `n` new namespaces `{tag}0…`, each joined by a veth pair to a bridge
/// in a hub namespace `{tag}H` (a switch), addresses `10.78.x.{i+1}/24`.
#[derive(Debug)]
pub struct Lan {
    pub hosts: Vec<End>,
    hub: String,
}

impl Lan {
    pub fn new(tag: &str, n: usize) -> Result<Lan, NetnsError> {
        let net = subnet(tag);
        // Built first so that a failure half-way removes whatever was made.
        let lan = Lan {
            hosts: (0..n)
                .map(|i| End {
                    ns: Some(format!("{tag}{i}")),
                    dev: format!("{tag}{i}"),
                    addr: format!("10.78.{net}.{}", i + 1),
                })
                .collect(),
            hub: format!("{tag}H"),
        };
        let hub = lan.hub.as_str();
        ip(&["netns", "add", hub])?;
        ip(&["-n", hub, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", hub, "link", "set", "br0", "up"])?;
        for e in &lan.hosts {
            let ns = e.ns.as_deref().expect("every host has a namespace");
            let port = format!("{}p", e.dev);
            ip(&["netns", "add", ns])?;
            ip(&["link", "add", &e.dev, "type", "veth", "peer", "name", &port])?;
            ip(&["link", "set", &port, "netns", hub])?;
            ip(&["-n", hub, "link", "set", &port, "master", "br0"])?;
            ip(&["-n", hub, "link", "set", &port, "up"])?;
            ip(&["link", "set", &e.dev, "netns", ns])?;
            let cidr = format!("{}/24", e.addr);
            ip(&["-n", ns, "addr", "add", &cidr, "dev", &e.dev])?;
            ip(&["-n", ns, "link", "set", &e.dev, "up"])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(lan)
    }
}

impl Drop for Lan {
    fn drop(&mut self) {
        for ns in self.hosts.iter().filter_map(|e| e.ns.as_deref()) {
            let _ = ip(&["netns", "del", ns]);
        }
        let _ = ip(&["netns", "del", &self.hub]);
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        // Deleting a namespace deletes the veth end inside it, and with it the pair.
        for e in &self.ends {
            match &e.ns {
                Some(ns) => _ = ip(&["netns", "del", ns]),
                None => _ = ip(&["link", "del", &e.dev]),
            }
        }
    }
}
