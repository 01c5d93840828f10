//! Is an interface a virtual CAN bus with nothing behind it? The facts the transmit policy
//! ([`super::TxPolicy`]) decides on, where they come from, and the decision.
//!
//! The bench transmits without `--allow-tx` only on an interface that is **certainly** a
//! `vcan` with nothing behind it. All of these must hold (any that fails, or cannot be read,
//! makes the interface count as real: the bench then only listens):
//!
//! 1. **Link kind `vcan`**: the rtnetlink `IFLA_LINKINFO` / `IFLA_INFO_KIND` of the link (what
//!    `ip -d link show` prints after `link/can`) is exactly `"vcan"`. can-dev drivers (USB,
//!    PCI, SPI adapters) report `"can"`, `vxcan` tunnels `"vxcan"`, and a link with no
//!    `IFLA_LINKINFO` at all (slcan before Linux 6.0, which had no rtnl_link_ops, and other
//!    line-discipline or out-of-tree drivers) reports nothing: none of them counts as virtual.
//!    A `vxcan` is refused as well, since its peer may sit in a namespace bridged to hardware.
//! 2. **No hardware device**: `/sys/class/net/IF` resolves under `/sys/devices/virtual/` and
//!    has no `device/driver` link (a USB, PCI or platform adapter has one, naming its driver).
//! 3. **No cangw rule**: no `can-gw` (cangw) routing rule has the interface as source or
//!    destination (read with an `RTM_GETROUTE` dump of family `AF_CAN`, which needs no
//!    privilege). A vcan bridged by cangw to another interface is a path onto that bus. When
//!    the `can_gw` module is loaded (`/sys/module/can_gw`) and the rules cannot be read, that
//!    is doubt, and doubt refuses.
//!
//! What the check cannot see: a user-space bridge (a process forwarding frames between a vcan
//! and a real bus, e.g. `cannelloni`, a `socketcand` client, or another hitchbench) and
//! rules added after the interface was opened. Use `--allow-tx` only when you know what the
//! interface is connected to; without it the bench refuses to send.
//!
//! The sysfs root is a parameter ([`SysfsFacts::read`]) so the decision is unit-tested on fake
//! sysfs trees; the netlink queries ([`link_kind`], [`cangw_rule_count`]) go to the running
//! kernel. The netlink messages are built and parsed here (a few fixed-layout structs and
//! rtattrs), not through a netlink crate.

use std::io;
use std::path::{Path, PathBuf};

use super::InterfaceKind;

/// What sysfs says about an interface.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SysfsFacts {
    /// `/sys/class/net/IF` resolved (None: no such node).
    pub node: Option<PathBuf>,
    /// Whether `node` lies under `<root>/devices/virtual/`.
    pub under_virtual: bool,
    /// The driver behind `device/driver` (the last path component of its target), if any.
    pub device_driver: Option<String>,
    /// `/sys/class/net/IF/ifindex`.
    pub ifindex: Option<u32>,
    /// Whether `<root>/module/can_gw` exists (the cangw module is loaded or built in).
    pub can_gw_loaded: bool,
}

impl SysfsFacts {
    /// Reads the facts about `iface` from the sysfs tree at `root` (`/sys` on a real system).
    /// Never fails: what cannot be read is absent.
    pub fn read(root: &Path, iface: &str) -> SysfsFacts {
        let class = root.join("class/net").join(iface);
        let node = std::fs::canonicalize(&class).ok();
        let virtual_root = std::fs::canonicalize(root.join("devices/virtual")).ok();
        let under_virtual = match (&node, &virtual_root) {
            (Some(n), Some(v)) => n.starts_with(v),
            _ => false,
        };
        let device_driver = std::fs::read_link(class.join("device/driver"))
            .ok()
            .and_then(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()));
        let ifindex = std::fs::read_to_string(class.join("ifindex"))
            .ok()
            .and_then(|s| s.trim().parse().ok());
        SysfsFacts {
            node,
            under_virtual,
            device_driver,
            ifindex,
            can_gw_loaded: root.join("module/can_gw").exists(),
        }
    }
}

/// The verdict on an interface, with the reason (shown in refusals and logs).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Classification {
    /// Virtual (transmit allowed) or physical (listen only without `--allow-tx`).
    pub kind: InterfaceKind,
    /// Why, naming the fact that decided.
    pub reason: String,
}

impl Classification {
    fn physical(reason: String) -> Self {
        Classification {
            kind: InterfaceKind::Physical,
            reason,
        }
    }
}

/// The decision from the facts (see the module docs for the rule). `link_kind`: the
/// `IFLA_INFO_KIND` (`Ok(None)`: the link reports none; `Err`: the query failed).
/// `cangw_rules`: the number of cangw rules naming the interface (`Err`: not readable).
pub fn classify(
    iface: &str,
    sysfs: &SysfsFacts,
    link_kind: &Result<Option<String>, String>,
    cangw_rules: &Result<usize, String>,
) -> Classification {
    if sysfs.node.is_none() {
        return Classification::physical(format!(
            "{iface} has no /sys/class/net node, so what it is cannot be checked"
        ));
    }
    if let Some(d) = &sysfs.device_driver {
        return Classification::physical(format!(
            "{iface} has a hardware device (sysfs device/driver = {d})"
        ));
    }
    if !sysfs.under_virtual {
        return Classification::physical(format!(
            "{iface} is not under /sys/devices/virtual (sysfs node {})",
            sysfs
                .node
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default()
        ));
    }
    match link_kind {
        Ok(Some(k)) if k == "vcan" => {}
        Ok(Some(k)) => {
            return Classification::physical(format!(
                "{iface} has link kind \"{k}\" (rtnetlink IFLA_INFO_KIND); only \"vcan\" counts as virtual"
            ));
        }
        Ok(None) => {
            return Classification::physical(format!(
                "{iface} reports no link kind (rtnetlink IFLA_INFO_KIND), as slcan before Linux 6.0 and other \
                 serial or out-of-tree adapters do; only \"vcan\" counts as virtual"
            ));
        }
        Err(e) => {
            return Classification::physical(format!(
                "the link kind of {iface} could not be read ({e}); only a confirmed \"vcan\" counts as virtual"
            ));
        }
    }
    match cangw_rules {
        Ok(0) => Classification {
            kind: InterfaceKind::Virtual,
            reason: format!(
                "{iface} is a vcan (link kind vcan, no hardware device, no cangw rule)"
            ),
        },
        Ok(n) => Classification::physical(format!(
            "{iface} is a vcan, but {n} cangw rule(s) route frames between it and another interface \
             (`cangw -L`), which may be a real bus"
        )),
        Err(e) => Classification::physical(format!(
            "{iface} is a vcan, but the cangw rules could not be read ({e}), so a bridge to a real bus cannot be ruled out"
        )),
    }
}

/// Classifies `iface` on the running system (`/sys` and rtnetlink).
pub fn classify_interface(iface: &str) -> Classification {
    let sysfs = SysfsFacts::read(Path::new("/sys"), iface);
    let kind = match sysfs.ifindex {
        Some(i) => link_kind(i).map_err(|e| e.to_string()),
        None => Err("no ifindex in sysfs".to_string()),
    };
    let rules = match sysfs.ifindex {
        Some(i) => match cangw_rule_count(i) {
            Ok(n) => Ok(n),
            // Nothing to read because nothing can route: the module is not there.
            Err(_) if !sysfs.can_gw_loaded => Ok(0),
            Err(e) => Err(e.to_string()),
        },
        None => Err("no ifindex in sysfs".to_string()),
    };
    let c = classify(iface, &sysfs, &kind, &rules);
    tracing::debug!(iface, kind = ?c.kind, reason = %c.reason, "interface classified");
    c
}

// ---- rtnetlink, by hand -------------------------------------------------------------------

const NLMSG_HDRLEN: usize = 16;
const NLMSG_ERROR: u16 = 2;
const NLMSG_DONE: u16 = 3;
const NLM_F_REQUEST: u16 = 0x1;
const NLM_F_DUMP: u16 = 0x300;
const RTM_NEWLINK: u16 = 16;
const RTM_GETLINK: u16 = 18;
const RTM_NEWROUTE: u16 = 24;
const RTM_GETROUTE: u16 = 26;
const IFLA_LINKINFO: u16 = 18;
const IFLA_INFO_KIND: u16 = 1;
/// linux/can/gw.h: `CGW_SRC_IF`, `CGW_DST_IF`.
const CGW_SRC_IF: u16 = 9;
const CGW_DST_IF: u16 = 10;
/// linux/can/gw.h `CGW_TYPE_CAN_CAN`.
const CGW_TYPE_CAN_CAN: u8 = 1;
const NLA_TYPE_MASK: u16 = 0x3FFF;

fn align4(n: usize) -> usize {
    (n + 3) & !3
}

fn u16_at(b: &[u8], at: usize) -> Option<u16> {
    Some(u16::from_ne_bytes(b.get(at..at + 2)?.try_into().ok()?))
}

fn u32_at(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_ne_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

/// Splits a buffer of netlink messages into (type, payload) pairs; stops at the first
/// malformed header.
pub(crate) fn split_messages(buf: &[u8]) -> Vec<(u16, &[u8])> {
    let mut out = Vec::new();
    let mut at = 0usize;
    while let (Some(len), Some(ty)) = (u32_at(buf, at), u16_at(buf, at + 4)) {
        let len = len as usize;
        if len < NLMSG_HDRLEN {
            break;
        }
        let Some(payload) = buf.get(at + NLMSG_HDRLEN..at + len) else {
            break;
        };
        out.push((ty, payload));
        at += align4(len);
    }
    out
}

/// Splits rtattrs into (type without flags, payload); stops at the first malformed one.
pub(crate) fn split_attrs(buf: &[u8]) -> Vec<(u16, &[u8])> {
    let mut out = Vec::new();
    let mut at = 0usize;
    while let (Some(len), Some(ty)) = (u16_at(buf, at), u16_at(buf, at + 2)) {
        let len = usize::from(len);
        if len < 4 {
            break;
        }
        let Some(payload) = buf.get(at + 4..at + len) else {
            break;
        };
        out.push((ty & NLA_TYPE_MASK, payload));
        at += align4(len);
    }
    out
}

/// The `IFLA_INFO_KIND` in an `RTM_NEWLINK` payload (ifinfomsg, 16 bytes, then rtattrs).
pub(crate) fn parse_link_kind(payload: &[u8]) -> Option<String> {
    let attrs = split_attrs(payload.get(16..)?);
    let (_, info) = attrs.into_iter().find(|(t, _)| *t == IFLA_LINKINFO)?;
    let (_, kind) = split_attrs(info)
        .into_iter()
        .find(|(t, _)| *t == IFLA_INFO_KIND)?;
    let end = kind.iter().position(|b| *b == 0).unwrap_or(kind.len());
    Some(String::from_utf8_lossy(kind.get(..end)?).into_owned())
}

/// Whether an `RTM_NEWROUTE` payload of family `AF_CAN` (struct rtcanmsg, 4 bytes, then
/// rtattrs) is a cangw rule with `ifindex` as source or destination.
pub(crate) fn cangw_rule_names(payload: &[u8], ifindex: u32) -> bool {
    if payload.first().map(|f| i32::from(*f)) != Some(libc::AF_CAN) {
        return false;
    }
    let Some(attrs) = payload.get(4..) else {
        return false;
    };
    split_attrs(attrs)
        .into_iter()
        .any(|(t, p)| (t == CGW_SRC_IF || t == CGW_DST_IF) && u32_at(p, 0) == Some(ifindex))
}

struct Fd(i32);
impl Drop for Fd {
    fn drop(&mut self) {
        // SAFETY: closing a descriptor this struct owns.
        unsafe { libc::close(self.0) };
    }
}

/// One rtnetlink request; returns the reply messages (type, payload) up to `NLMSG_DONE` (dump)
/// or the first reply (single request). An `NLMSG_ERROR` with a non-zero code is that errno.
fn rtnetlink(msg_type: u16, flags: u16, body: &[u8]) -> io::Result<Vec<(u16, Vec<u8>)>> {
    // SAFETY: socket(2) with constant arguments.
    let fd = unsafe {
        libc::socket(
            libc::AF_NETLINK,
            libc::SOCK_RAW | libc::SOCK_CLOEXEC,
            libc::NETLINK_ROUTE,
        )
    };
    if fd < 0 {
        return Err(io::Error::last_os_error());
    }
    let fd = Fd(fd);
    let tv = libc::timeval {
        tv_sec: 1,
        tv_usec: 0,
    };
    // SAFETY: setsockopt with a live timeval and its size.
    unsafe {
        libc::setsockopt(
            fd.0,
            libc::SOL_SOCKET,
            libc::SO_RCVTIMEO,
            (&tv as *const libc::timeval).cast(),
            std::mem::size_of::<libc::timeval>() as libc::socklen_t,
        )
    };
    let len = NLMSG_HDRLEN + body.len();
    let mut req = Vec::with_capacity(align4(len));
    req.extend_from_slice(&(len as u32).to_ne_bytes());
    req.extend_from_slice(&msg_type.to_ne_bytes());
    req.extend_from_slice(&(flags | NLM_F_REQUEST).to_ne_bytes());
    req.extend_from_slice(&1u32.to_ne_bytes()); // sequence
    req.extend_from_slice(&0u32.to_ne_bytes()); // port id: the kernel's
    req.extend_from_slice(body);
    // SAFETY: send(2) of a live buffer to the kernel (the socket's default peer).
    let n = unsafe { libc::send(fd.0, req.as_ptr().cast(), req.len(), 0) };
    if n < 0 {
        return Err(io::Error::last_os_error());
    }
    let dump = flags & NLM_F_DUMP != 0;
    let mut out = Vec::new();
    let mut buf = vec![0u8; 32 * 1024];
    // A dump of a few rules fits in a few buffers; bound the loop anyway.
    for _ in 0..1024 {
        // SAFETY: recv(2) into a live buffer of its length.
        let n = unsafe { libc::recv(fd.0, buf.as_mut_ptr().cast(), buf.len(), 0) };
        if n < 0 {
            return Err(io::Error::last_os_error());
        }
        let got = buf.get(..n as usize).unwrap_or(&[]);
        if got.is_empty() {
            return Err(io::Error::other("netlink: empty reply"));
        }
        for (ty, payload) in split_messages(got) {
            match ty {
                NLMSG_DONE => return Ok(out),
                NLMSG_ERROR => {
                    let code = u32_at(payload, 0).map_or(0, |c| c as i32);
                    if code != 0 {
                        return Err(io::Error::from_raw_os_error(-code));
                    }
                    if !dump {
                        return Ok(out);
                    }
                }
                _ => {
                    out.push((ty, payload.to_vec()));
                    if !dump {
                        return Ok(out);
                    }
                }
            }
        }
    }
    Err(io::Error::other("netlink: dump did not end"))
}

/// The rtnetlink link kind (`IFLA_INFO_KIND`) of interface `ifindex`: `Ok(None)` when the
/// link reports none.
pub fn link_kind(ifindex: u32) -> io::Result<Option<String>> {
    let mut ifi = [0u8; 16];
    ifi[0] = libc::AF_UNSPEC as u8;
    ifi[4..8].copy_from_slice(&(ifindex as i32).to_ne_bytes());
    let replies = rtnetlink(RTM_GETLINK, 0, &ifi)?;
    let (_, payload) = replies
        .into_iter()
        .find(|(t, _)| *t == RTM_NEWLINK)
        .ok_or_else(|| io::Error::other("netlink: no RTM_NEWLINK reply"))?;
    Ok(parse_link_kind(&payload))
}

/// The number of cangw (can-gw) rules with `ifindex` as source or destination.
pub fn cangw_rule_count(ifindex: u32) -> io::Result<usize> {
    let msg = [libc::AF_CAN as u8, CGW_TYPE_CAN_CAN, 0, 0];
    let replies = rtnetlink(RTM_GETROUTE, NLM_F_DUMP, &msg)?;
    Ok(replies
        .iter()
        .filter(|(t, p)| *t == RTM_NEWROUTE && cangw_rule_names(p, ifindex))
        .count())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::symlink;

    fn attr(ty: u16, payload: &[u8]) -> Vec<u8> {
        let mut v = Vec::new();
        v.extend_from_slice(&((4 + payload.len()) as u16).to_ne_bytes());
        v.extend_from_slice(&ty.to_ne_bytes());
        v.extend_from_slice(payload);
        v.resize(align4(v.len()), 0);
        v
    }

    /// A fake sysfs tree: `class/net/NAME -> ../../devices/<dev_path>/net/NAME`, optionally a
    /// `device/driver` link, the `ifindex` file, optionally `module/can_gw`.
    fn fake_sysfs(root: &Path, name: &str, dev_path: &str, driver: Option<&str>, can_gw: bool) {
        let dev = root.join("devices").join(dev_path).join("net").join(name);
        std::fs::create_dir_all(&dev).unwrap();
        std::fs::create_dir_all(root.join("devices/virtual")).unwrap();
        std::fs::create_dir_all(root.join("class/net")).unwrap();
        std::fs::write(dev.join("ifindex"), "7\n").unwrap();
        symlink(&dev, root.join("class/net").join(name)).unwrap();
        if let Some(d) = driver {
            let drv = root.join("bus/usb/drivers").join(d);
            std::fs::create_dir_all(&drv).unwrap();
            let parent = root.join("devices").join(dev_path);
            symlink(&parent, dev.join("device")).unwrap();
            symlink(&drv, parent.join("driver")).unwrap();
        }
        if can_gw {
            std::fs::create_dir_all(root.join("module/can_gw")).unwrap();
        }
    }

    fn vcan() -> Result<Option<String>, String> {
        Ok(Some("vcan".into()))
    }

    #[test]
    fn a_vcan_without_device_or_rule_is_virtual() {
        let t = tempfile::tempdir().unwrap();
        fake_sysfs(t.path(), "vcan0", "virtual", None, true);
        let s = SysfsFacts::read(t.path(), "vcan0");
        assert!(s.under_virtual && s.device_driver.is_none(), "{s:?}");
        assert_eq!(s.ifindex, Some(7));
        assert!(s.can_gw_loaded);
        let c = classify("vcan0", &s, &vcan(), &Ok(0));
        assert_eq!(c.kind, InterfaceKind::Virtual, "{}", c.reason);
    }

    #[test]
    fn a_usb_adapter_is_physical_by_its_driver_whatever_its_kind() {
        let t = tempfile::tempdir().unwrap();
        fake_sysfs(
            t.path(),
            "can0",
            "pci0000:00/0000:00:14.0/usb1/1-1/1-1:1.0",
            Some("gs_usb"),
            false,
        );
        let s = SysfsFacts::read(t.path(), "can0");
        assert_eq!(s.device_driver.as_deref(), Some("gs_usb"));
        assert!(!s.under_virtual);
        // Even a (mis)reported link kind "vcan" does not make it virtual.
        let c = classify("can0", &s, &vcan(), &Ok(0));
        assert_eq!(c.kind, InterfaceKind::Physical);
        assert!(c.reason.contains("gs_usb"), "{}", c.reason);
    }

    #[test]
    fn an_old_slcan_under_devices_virtual_without_link_kind_is_physical() {
        // slcan before Linux 6.0: a line discipline, node under /sys/devices/virtual, no
        // device link, no IFLA_LINKINFO. It looked virtual to a sysfs-only check.
        let t = tempfile::tempdir().unwrap();
        fake_sysfs(t.path(), "slcan0", "virtual", None, false);
        let s = SysfsFacts::read(t.path(), "slcan0");
        assert!(s.under_virtual && s.device_driver.is_none());
        let c = classify("slcan0", &s, &Ok(None), &Ok(0));
        assert_eq!(c.kind, InterfaceKind::Physical);
        assert!(c.reason.contains("slcan"), "{}", c.reason);
    }

    #[test]
    fn other_kinds_unreadable_facts_and_cangw_bridges_are_physical() {
        let t = tempfile::tempdir().unwrap();
        fake_sysfs(t.path(), "vx0", "virtual", None, true);
        let s = SysfsFacts::read(t.path(), "vx0");
        for kind in ["vxcan", "can", "slcan", ""] {
            let c = classify("vx0", &s, &Ok(Some(kind.into())), &Ok(0));
            assert_eq!(c.kind, InterfaceKind::Physical, "kind {kind:?}");
            assert!(c.reason.contains(&format!("\"{kind}\"")), "{}", c.reason);
        }
        let c = classify("vx0", &s, &Err("EPERM".into()), &Ok(0));
        assert_eq!(c.kind, InterfaceKind::Physical);
        let c = classify("vx0", &s, &vcan(), &Ok(2));
        assert_eq!(c.kind, InterfaceKind::Physical);
        assert!(c.reason.contains("2 cangw rule"), "{}", c.reason);
        let c = classify("vx0", &s, &vcan(), &Err("EACCES".into()));
        assert_eq!(c.kind, InterfaceKind::Physical);
        // No sysfs node at all.
        let none = SysfsFacts::read(t.path(), "nope0");
        assert_eq!(none.node, None);
        assert_eq!(
            classify("nope0", &none, &vcan(), &Ok(0)).kind,
            InterfaceKind::Physical
        );
    }

    #[test]
    fn link_kind_and_cangw_attributes_are_parsed_from_kernel_layouts() {
        // RTM_NEWLINK: ifinfomsg (16 bytes), IFLA_IFNAME, IFLA_LINKINFO { IFLA_INFO_KIND "vcan" }
        // (nested flag set, as the kernel sends it).
        let mut p = vec![0u8; 16];
        p.extend(attr(3, b"vcan0\0"));
        let info = attr(IFLA_INFO_KIND, b"vcan\0");
        p.extend(attr(IFLA_LINKINFO | 0x8000, &info));
        assert_eq!(parse_link_kind(&p).as_deref(), Some("vcan"));
        // No IFLA_LINKINFO: no kind.
        let mut q = vec![0u8; 16];
        q.extend(attr(3, b"slcan0\0"));
        assert_eq!(parse_link_kind(&q), None);
        // Truncated: no panic, no kind.
        assert_eq!(parse_link_kind(&p[..p.len() - 6]), None);
        assert_eq!(parse_link_kind(&[1, 2, 3]), None);
        // A cangw rule vcan7 -> ifindex 9.
        let mut r = vec![libc::AF_CAN as u8, CGW_TYPE_CAN_CAN, 0, 0];
        r.extend(attr(CGW_SRC_IF, &7u32.to_ne_bytes()));
        r.extend(attr(CGW_DST_IF, &9u32.to_ne_bytes()));
        assert!(cangw_rule_names(&r, 7) && cangw_rule_names(&r, 9));
        assert!(!cangw_rule_names(&r, 8));
        // An IPv4 route (family AF_INET) from a fallback dump is not a rule.
        let mut v4 = r.clone();
        v4[0] = libc::AF_INET as u8;
        assert!(!cangw_rule_names(&v4, 7));
        // Messages: two back to back, then garbage.
        let mut buf = Vec::new();
        for (ty, body) in [(RTM_NEWROUTE, &r[..]), (NLMSG_DONE, &[0u8; 4][..])] {
            buf.extend_from_slice(&((16 + body.len()) as u32).to_ne_bytes());
            buf.extend_from_slice(&ty.to_ne_bytes());
            buf.extend_from_slice(&[0u8; 10]);
            buf.extend_from_slice(body);
        }
        buf.extend_from_slice(&[0xFF; 7]);
        let m = split_messages(&buf);
        assert_eq!(m.len(), 2);
        assert_eq!(m[0].0, RTM_NEWROUTE);
        assert_eq!(m[0].1, &r[..]);
        assert_eq!(m[1].0, NLMSG_DONE);
    }
}
