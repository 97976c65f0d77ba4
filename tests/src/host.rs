//! Pieces of this machine the fault suite reconfigures, each undone when its guard drops:
//! a second network host (a network namespace joined by a veth pair, shaped with `tc` on both
//! ends), and small file systems (a tmpfs of a fixed size, an ext4 image on a loop device
//! backed by a tmpfs). They need root (CAP_NET_ADMIN, CAP_SYS_ADMIN); [`require_root`] says
//! so clearly instead of failing half-way.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs `program args...`, panicking with its output unless it exits 0.
pub fn sh(program: &str, args: &[&str]) -> String {
    let out = Command::new(program)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {program}: {e}"));
    assert!(
        out.status.success(),
        "`{program} {}` failed ({}): {}{}",
        args.join(" "),
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Like [`sh`], ignoring failure (for undoing what may be half-made).
fn sh_quiet(program: &str, args: &[&str]) {
    let _ = Command::new(program).args(args).output();
}

/// Panics unless this process is root: these tests change network and mount tables.
pub fn require_root(test: &str) {
    // SAFETY: geteuid has no preconditions.
    let euid = unsafe { libc::geteuid() };
    assert_eq!(
        euid, 0,
        "{test} needs root (network namespaces, tc, mount, losetup); run it as root"
    );
}

/// A network namespace `hrl-<tag>` joined to this host by a veth pair: the host end has
/// `10.213.<n>.1/24`, the namespace end `10.213.<n>.2/24`. Dropping it deletes both.
pub struct Netns {
    pub name: String,
    host_if: String,
    ns_if: String,
    /// The host end's address: servers bind it so the namespace can reach them.
    pub host_address: String,
}

impl Netns {
    pub fn create() -> Netns {
        let n = std::process::id() % 250 + 1;
        let name = format!("hrl-{n}");
        let (host_if, ns_if) = (format!("hrlh{n}"), format!("hrla{n}"));
        // Leftovers of an earlier run that died before its guard dropped.
        sh_quiet("ip", &["netns", "del", &name]);
        sh_quiet("ip", &["link", "del", &host_if]);
        sh("ip", &["netns", "add", &name]);
        let netns = Netns {
            name: name.clone(),
            host_if: host_if.clone(),
            ns_if: ns_if.clone(),
            host_address: format!("10.213.{n}.1"),
        };
        sh(
            "ip",
            &[
                "link", "add", &host_if, "type", "veth", "peer", "name", &ns_if,
            ],
        );
        sh("ip", &["link", "set", &ns_if, "netns", &name]);
        sh(
            "ip",
            &["addr", "add", &format!("10.213.{n}.1/24"), "dev", &host_if],
        );
        sh("ip", &["link", "set", &host_if, "up"]);
        sh(
            "ip",
            &[
                "-n",
                &name,
                "addr",
                "add",
                &format!("10.213.{n}.2/24"),
                "dev",
                &ns_if,
            ],
        );
        sh("ip", &["-n", &name, "link", "set", &ns_if, "up"]);
        sh("ip", &["-n", &name, "link", "set", "lo", "up"]);
        netns
    }

    /// The wrapper that runs a program inside the namespace.
    pub fn wrapper(&self) -> [&str; 4] {
        ["ip", "netns", "exec", self.name.as_str()]
    }

    /// `tc qdisc replace dev <end> root <qdisc>` on both ends (each end shapes what it sends),
    /// e.g. `tbf rate 8mbit burst 16kbit latency 30ms` (a slow link whose short queue drops
    /// what overflows it). `netem` would add delay and random loss, but this machine's kernel
    /// has no `sch_netem` (nor `prio`, `fq_codel`); `tbf`, `htb` and `pfifo` are there.
    pub fn shape(&self, qdisc: &str) {
        let qdisc: Vec<&str> = qdisc.split_whitespace().collect();
        let mut host = vec!["qdisc", "replace", "dev", self.host_if.as_str(), "root"];
        host.extend(&qdisc);
        sh("tc", &host);
        let mut inside = vec![
            "-n",
            self.name.as_str(),
            "qdisc",
            "replace",
            "dev",
            self.ns_if.as_str(),
            "root",
        ];
        inside.extend(&qdisc);
        sh("tc", &inside);
    }

    /// Packets the two ends' qdiscs have dropped (`tc -s qdisc`: "dropped N"). A
    /// [`Netns::shape`] with the same qdisc kind changes it in place and keeps the count.
    pub fn dropped(&self) -> u64 {
        let count = |out: String| -> u64 {
            out.split("dropped ")
                .skip(1)
                .filter_map(|rest| {
                    rest.split(|c: char| !c.is_ascii_digit())
                        .next()?
                        .parse::<u64>()
                        .ok()
                })
                .sum()
        };
        let host = sh("tc", &["-s", "qdisc", "show", "dev", &self.host_if]);
        let inside = sh(
            "tc",
            &["-n", &self.name, "-s", "qdisc", "show", "dev", &self.ns_if],
        );
        count(host) + count(inside)
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        sh_quiet("ip", &["netns", "del", &self.name]);
        sh_quiet("ip", &["link", "del", &self.host_if]);
    }
}

/// A file system mounted at `at`, unmounted (lazily, so a test that failed with files open
/// still cleans up) when dropped, and then its loop device detached.
pub struct Mount {
    pub at: PathBuf,
    loop_device: Option<String>,
}

impl Mount {
    /// A tmpfs of `size` (mount's syntax: `3m`) at `at` (created if needed).
    pub fn tmpfs(at: &Path, size: &str) -> Mount {
        std::fs::create_dir_all(at).unwrap();
        let at_s = at.to_str().expect("UTF-8 path");
        sh(
            "mount",
            &["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs", at_s],
        );
        Mount {
            at: at.to_path_buf(),
            loop_device: None,
        }
    }

    /// Grows (or shrinks) a tmpfs in place: what a full disk given more space looks like.
    pub fn resize(&self, size: &str) {
        sh(
            "mount",
            &[
                "-o",
                &format!("remount,size={size}"),
                self.at.to_str().unwrap(),
            ],
        );
    }

    /// An ext4 file system of `image_size` in a sparse image file at `image`, on a loop
    /// device, mounted at `at` with `errors=continue`. When the file system under `image`
    /// (a small tmpfs) fills, the loop device's writes fail and fsync in `at` returns EIO:
    /// a real failed fsync, with the kernel's page-cache behaviour, no injection.
    pub fn ext4_image(image: &Path, image_size: &str, at: &Path) -> Mount {
        std::fs::create_dir_all(at).unwrap();
        let image_s = image.to_str().expect("UTF-8 path");
        sh("truncate", &["-s", image_size, image_s]);
        sh(
            "mkfs.ext4",
            &[
                "-q",
                "-E",
                "lazy_itable_init=1,lazy_journal_init=1",
                image_s,
            ],
        );
        let device = sh("losetup", &["-f", "--show", image_s]).trim().to_string();
        let mount = Mount {
            at: at.to_path_buf(),
            loop_device: Some(device.clone()),
        };
        sh(
            "mount",
            &["-o", "errors=continue", &device, at.to_str().unwrap()],
        );
        mount
    }

    /// Unmounts, checks and repairs the image (`e2fsck -fy`, as an operator would after an
    /// I/O error) and mounts it again; returns what e2fsck said.
    pub fn fsck_and_remount(&self) -> String {
        let device = self.loop_device.as_deref().expect("an ext4 image mount");
        let at = self.at.to_str().unwrap();
        sh("umount", &[at]);
        let out = Command::new("e2fsck")
            .args(["-fy", device])
            .output()
            .expect("run e2fsck");
        // 0: clean, 1: errors corrected; more is a file system e2fsck could not repair.
        assert!(
            matches!(out.status.code(), Some(0 | 1)),
            "e2fsck {device}: {}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        sh("mount", &["-o", "errors=continue", device, at]);
        format!(
            "{}{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        )
    }

    /// Percent of the file system in use.
    pub fn used_percent(&self) -> u64 {
        let out = sh("df", &["--output=pcent", self.at.to_str().unwrap()]);
        out.lines()
            .nth(1)
            .and_then(|l| l.trim().trim_end_matches('%').parse().ok())
            .unwrap_or(0)
    }
}

impl Drop for Mount {
    fn drop(&mut self) {
        sh_quiet("umount", &["-l", self.at.to_str().unwrap_or("")]);
        if let Some(device) = &self.loop_device {
            sh_quiet("losetup", &["-d", device]);
        }
    }
}
