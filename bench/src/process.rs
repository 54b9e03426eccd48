//! Starting handful processes for the benchmarks and the tests and
//! waiting until they are ready, on this host or in one of two network
//! namespaces that stand for two hosts.

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, Once};

/// Whether this process may make network namespaces (it runs as root):
/// what a test standing up two hosts on one machine needs. When not, says
/// on stderr that `test` passes without running, and why.
pub fn namespaces_allowed(test: &str) -> bool {
    // SAFETY: geteuid has no preconditions and cannot fail.
    let root = unsafe { libc::geteuid() } == 0;
    if !root {
        eprintln!("SKIPPED {test}: needs root to make network namespaces (CI runs as root)");
    }
    root
}

/// A child process stopped (SIGKILL) if the bench fails.
pub struct Proc(pub Option<Child>);

impl Drop for Proc {
    fn drop(&mut self) {
        if let Some(c) = self.0.as_mut() {
            let _ = c.kill();
            let _ = c.wait();
            leftovers().children.retain(|&pid| pid != c.id());
        }
    }
}

impl Proc {
    /// Waits for the child to end by itself; its output (the pipes it was
    /// started with).
    pub fn wait_with_output(mut self) -> std::io::Result<std::process::Output> {
        let child = self.0.take().expect("running");
        let pid = child.id();
        let out = child.wait_with_output();
        // Ended and reaped: its pid may be another process's from now on.
        leftovers().children.retain(|&p| p != pid);
        out
    }
}

/// What this process has made outside itself and drops remove: the
/// children it started and the namespaces it made. A signal that ends the
/// process skips the drops, so once it has made a namespace SIGINT or
/// SIGTERM undoes these and exits (a bench stopped with Ctrl-C leaves no
/// namespaces, veth pairs or gateways behind).
struct Leftovers {
    children: Vec<u32>,
    namespaces: Vec<String>,
}

static LEFTOVERS: Mutex<Leftovers> = Mutex::new(Leftovers {
    children: Vec::new(),
    namespaces: Vec::new(),
});

fn leftovers() -> std::sync::MutexGuard<'static, Leftovers> {
    // A panic elsewhere while holding it leaves lists still worth undoing.
    LEFTOVERS.lock().unwrap_or_else(|e| e.into_inner())
}

/// From the first namespace on: SIGINT or SIGTERM stops the children
/// (SIGTERM, their clean finish), deletes the namespaces and exits with
/// 128 + the signal.
fn undo_leftovers_on_signal() -> anyhow::Result<()> {
    static INSTALLED: Once = Once::new();
    let mut result = Ok(());
    INSTALLED.call_once(|| {
        use signal_hook::consts::{SIGINT, SIGTERM};
        match signal_hook::iterator::Signals::new([SIGINT, SIGTERM]) {
            Ok(mut signals) => {
                std::thread::spawn(move || {
                    if let Some(sig) = signals.forever().next() {
                        let left = leftovers();
                        for &pid in &left.children {
                            // SAFETY: kill(2) on a pid of ours; no memory involved.
                            unsafe { libc::kill(pid as libc::pid_t, libc::SIGTERM) };
                        }
                        for ns in &left.namespaces {
                            delete_namespace(ns);
                        }
                        std::process::exit(128 + sig);
                    }
                });
            }
            Err(e) => result = Err(anyhow::anyhow!("watching for SIGINT and SIGTERM: {e}")),
        }
    });
    result
}

/// Deleting a namespace removes its end of a veth pair, and so both; its
/// processes keep it until they end.
fn delete_namespace(ns: &str) {
    let _ = Command::new("ip")
        .args(["netns", "del", ns])
        .stderr(Stdio::null())
        .status();
}

/// Starts `exe args` with host id `host` and returns once a line of its
/// log contains `ready` (its log is drained from then on).
pub fn spawn_ready(exe: &Path, host: &str, args: &[String], ready: &str) -> anyhow::Result<Proc> {
    spawn_ready_in(None, exe, host, args, ready)
}

/// [`spawn_ready`] inside network namespace `netns`, if given (`ip netns
/// exec` replaces itself with `exe`: the child is the process).
pub fn spawn_ready_in(
    netns: Option<&str>,
    exe: &Path,
    host: &str,
    args: &[String],
    ready: &str,
) -> anyhow::Result<Proc> {
    let mut cmd = match netns {
        Some(ns) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", ns]).arg(exe);
            c
        }
        None => Command::new(exe),
    };
    let mut child = cmd
        .args(args)
        .env("HANDFUL_HOST", host)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|e| anyhow::anyhow!("starting {}: {e}", exe.display()))?;
    leftovers().children.push(child.id());
    let mut err = BufReader::new(child.stderr.take().expect("piped"));
    let mut line = String::new();
    let mut log = String::new();
    loop {
        line.clear();
        if err.read_line(&mut line)? == 0 {
            let _ = child.kill();
            let _ = child.wait();
            leftovers().children.retain(|&pid| pid != child.id());
            anyhow::bail!(
                "{} {} ended before it was ready{}: {}",
                exe.display(),
                args.join(" "),
                netns.map(|ns| format!(" (in {ns})")).unwrap_or_default(),
                log.trim_end()
            );
        }
        if line.contains(ready) {
            break;
        }
        // Kept short: enough to say why it ended.
        if log.len() < 4000 {
            log.push_str(&line);
        }
    }
    std::thread::spawn(move || for _ in err.lines() {});
    Ok(Proc(Some(child)))
}

/// SIGINT, then its output once it has ended.
pub fn interrupt(p: &mut Proc) -> anyhow::Result<std::process::Output> {
    let pid = p.0.as_ref().expect("running").id();
    // SIGINT: a clean finish. On failure the child stays in `p`, whose
    // drop kills and reaps it.
    let ok = Command::new("kill")
        .args(["-2", &pid.to_string()])
        .status()?
        .success();
    anyhow::ensure!(ok, "could not signal process {pid}");
    let child = Proc(p.0.take());
    Ok(child.wait_with_output()?)
}

/// Two "hosts" on this machine joined over Zenoh: a `handful gateway` with
/// host id `host_a` listening, one with `host_b` connected to it, both up.
/// On loopback (a free port), or, given `link` (a pair and a port), each
/// gateway in its own network namespace and the Zenoh link over the veth
/// pair between them.
/// Returns them and A's endpoint (for the other processes of the benchmark
/// to connect to; from B's namespace, given `link`).
pub fn gateway_pair(
    exe: &Path,
    robot: &str,
    host_a: &str,
    host_b: &str,
    link: Option<(&NamespacePair, u16)>,
) -> anyhow::Result<(Proc, Proc, String)> {
    let endpoint = match link {
        Some((pair, port)) => format!("tcp/{}:{port}", pair.ip_a),
        None => {
            let port = std::net::TcpListener::bind("127.0.0.1:0")?
                .local_addr()?
                .port();
            format!("tcp/127.0.0.1:{port}")
        }
    };
    let args = |flag: &str| -> Vec<String> {
        [
            "gateway",
            "--robot",
            robot,
            flag,
            &endpoint,
            "--no-multicast-scouting",
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    let (ns_a, ns_b) = match link {
        Some((pair, _)) => (Some(pair.a.as_str()), Some(pair.b.as_str())),
        None => (None, None),
    };
    let a = spawn_ready_in(ns_a, exe, host_a, &args("-l"), "gateway up")?;
    let b = spawn_ready_in(ns_b, exe, host_b, &args("-e"), "gateway up")?;
    Ok((a, b, endpoint))
}

/// Two Linux network namespaces joined by a veth pair: two "hosts" with
/// their own network stacks on this machine (root and iproute2 needed).
/// Both are deleted on drop, and with them the pair.
pub struct NamespacePair {
    pub a: String,
    pub b: String,
    pub ip_a: String,
    pub ip_b: String,
    /// A's end of the link (to take it down and up).
    pub veth_a: String,
    pub veth_b: String,
    /// The next port [`NamespacePair::fresh_port`] hands out.
    next_port: std::cell::Cell<u16>,
}

impl NamespacePair {
    /// A port not used before in these namespaces (nothing else listens in
    /// them; a port once used may still be held by a closing socket).
    pub fn fresh_port(&self) -> u16 {
        let port = self.next_port.get();
        self.next_port.set(port + 1);
        port
    }

    /// Namespaces `hf<tag>a` and `hf<tag>b`, the veth ends `v<tag>a` and
    /// `v<tag>b` (at most 15 bytes: keep `tag` to 12), addresses
    /// 10.`net[0]`.`net[1]`.1 and .2. Pairs made at once need distinct tags.
    pub fn create(tag: &str, net: [u8; 2]) -> anyhow::Result<NamespacePair> {
        anyhow::ensure!(
            !tag.is_empty() && tag.len() <= 12 && tag.bytes().all(|b| b.is_ascii_alphanumeric()),
            "namespace tag {tag:?}: give 1 to 12 ASCII letters or digits"
        );
        let net = format!("10.{}.{}", net[0], net[1]);
        // Made before the namespaces: a failure half way is undone on drop.
        let mut pair = NamespacePair {
            a: String::new(),
            b: String::new(),
            ip_a: format!("{net}.1"),
            ip_b: format!("{net}.2"),
            veth_a: format!("v{tag}a"),
            veth_b: format!("v{tag}b"),
            next_port: std::cell::Cell::new(7447),
        };
        undo_leftovers_on_signal()?;
        for (side, ns) in [("a", &mut pair.a), ("b", &mut pair.b)] {
            let name = format!("hf{tag}{side}");
            // Listed first: a signal between the two deletes it too.
            leftovers().namespaces.push(name.clone());
            let made = ip(&["netns", "add", &name]);
            if made.is_err() {
                leftovers().namespaces.retain(|n| *n != name);
            }
            made?;
            *ns = name;
        }
        let (va, vb) = (pair.veth_a.clone(), pair.veth_b.clone());
        ip(&["link", "add", &va, "type", "veth", "peer", "name", &vb])?;
        for (ns, dev, addr) in [(&pair.a, &va, &pair.ip_a), (&pair.b, &vb, &pair.ip_b)] {
            ip(&["link", "set", dev, "netns", ns])?;
            ip(&["-n", ns, "addr", "add", &format!("{addr}/24"), "dev", dev])?;
            ip(&["-n", ns, "link", "set", dev, "up"])?;
            ip(&["-n", ns, "link", "set", "lo", "up"])?;
        }
        Ok(pair)
    }
}

impl Drop for NamespacePair {
    fn drop(&mut self) {
        for ns in [&self.a, &self.b] {
            if !ns.is_empty() {
                delete_namespace(ns);
                leftovers().namespaces.retain(|n| n != ns);
            }
        }
        // A pair made before its namespaces failed.
        let _ = Command::new("ip")
            .args(["link", "del", &self.veth_a])
            .stderr(Stdio::null())
            .status();
    }
}

/// `ip args`, which must succeed.
fn ip(args: &[&str]) -> anyhow::Result<()> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| anyhow::anyhow!("running `ip` (iproute2): {e}"))?;
    anyhow::ensure!(
        out.status.success(),
        "`ip {}` failed (two network namespaces need root and iproute2): {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr).trim()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn namespaces() -> String {
        let out = Command::new("ip").args(["netns", "list"]).output().unwrap();
        String::from_utf8_lossy(&out.stdout).into_owned()
    }

    #[test]
    fn a_bad_namespace_tag_is_refused_before_anything_is_made() {
        for tag in ["", "has space", "much-too-long-tag", "thirteenchars"] {
            let e = NamespacePair::create(tag, [79, 1]).err().expect(tag);
            assert!(e.to_string().contains("namespace tag"), "{tag}: {e}");
        }
    }

    /// Needs root (CI runs as root): both ends are addressed, and all is
    /// gone after drop. (The link carrying traffic: `bench bus
    /// --namespaces`'s test.)
    #[test]
    fn a_namespace_pair_is_joined_and_removed_on_drop() {
        if !namespaces_allowed("a_namespace_pair_is_joined_and_removed_on_drop") {
            return;
        }
        let tag = format!("t{}", std::process::id());
        let pair = NamespacePair::create(&tag, [79, 2]).unwrap();
        assert!(namespaces().contains(&pair.a) && namespaces().contains(&pair.b));
        for (ns, ip) in [(&pair.a, &pair.ip_a), (&pair.b, &pair.ip_b)] {
            let out = Command::new("ip")
                .args(["-n", ns, "addr", "show", "up"])
                .output()
                .unwrap();
            assert!(
                String::from_utf8_lossy(&out.stdout).contains(ip.as_str()),
                "{ns}"
            );
        }
        assert_ne!(pair.fresh_port(), pair.fresh_port());
        let (a, b) = (pair.a.clone(), pair.b.clone());
        drop(pair);
        let left = namespaces();
        assert!(!left.contains(&a) && !left.contains(&b), "{left}");
        // The same tag again: nothing of the first is in the way.
        drop(NamespacePair::create(&tag, [79, 2]).unwrap());
    }
}
