//! Hosts on one machine: Linux network namespaces joined by a veth pair, for tests and
//! benchmarks whose bytes must really cross a network link (not loopback). Needs root and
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
        // A /24 picked from the tag, so concurrent links of different tags rarely share one.
        let net = tag.bytes().fold(7u32, |h, b| h.wrapping_mul(31) ^ b as u32) % 250 + 1;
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
        match &self.ends[i].ns {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(program);
                c
            }
            None => Command::new(program),
        }
    }

    /// Bytes received so far on end `i`'s device.
    pub fn rx_bytes(&self, i: usize) -> u64 {
        let path = format!("/sys/class/net/{}/statistics/rx_bytes", self.ends[i].dev);
        let out = self.command(i, "cat").arg(path).output();
        out.ok()
            .and_then(|o| String::from_utf8_lossy(&o.stdout).trim().parse().ok())
            .unwrap_or(0)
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
