//! Transport security on a standard Zenoh deployment: a fleet CA and a
//! certificate per node and router for mutual TLS, and the router's access
//! control list generated from the trust file (default deny; each node may
//! put only on the keys the trust file allows it).
//!
//! Both are plain Zenoh configuration: [`router_config`] writes a JSON5 file
//! that the stock `zenohd -c FILE` runs as well as our own router does.
//! Signatures ([`crate::codec::seal`]) protect each message end to end;
//! this keeps those without a fleet certificate off the network, and makes
//! the router itself refuse a node's put on another node's key.

use std::net::IpAddr;
use std::path::{Path, PathBuf};

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose,
    SanType,
};
use serde_json::json;

use crate::envelope::NodeId;
use crate::identity::{IdentityError, TrustFile};
use crate::keys::ROOT;

/// The fleet CA's certificate in a key folder.
pub const CA_CERT: &str = "ca.crt";
/// The fleet CA's private key (0600; keep it offline in a real fleet).
pub const CA_KEY: &str = "ca.key";

/// A certificate's common name for `node`: what the ACL's subjects match.
pub fn common_name(node: &NodeId) -> String {
    format!("{}-{}", node.role, node.id)
}

/// The certificate and TLS key files of `name` (a node's common name, or `router-<id>`).
pub fn cert_files(dir: &Path, name: &str) -> (PathBuf, PathBuf) {
    (dir.join(format!("{name}.crt")), dir.join(format!("{name}.tls.key")))
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> IdentityError + '_ {
    move |e| IdentityError::Io { path: path.to_owned(), message: e.to_string() }
}

fn pki(path: &Path) -> impl Fn(rcgen::Error) -> IdentityError + '_ {
    move |e| IdentityError::Io { path: path.to_owned(), message: format!("making certificates: {e}") }
}

fn write_secret(path: &Path, text: &str) -> Result<(), IdentityError> {
    use std::io::Write;
    use std::os::unix::fs::OpenOptionsExt;
    let mut f =
        std::fs::OpenOptions::new().write(true).create(true).truncate(true).mode(0o600).open(path).map_err(io(path))?;
    f.write_all(text.as_bytes()).map_err(io(path))
}

/// Makes a fleet CA in `dir` and signs a certificate for every node and for
/// each router in `routers` (name, addresses it is reached at).
pub fn make_certificates(
    dir: &Path,
    fleet: &str,
    nodes: &[NodeId],
    routers: &[(String, Vec<IpAddr>)],
) -> Result<(), IdentityError> {
    make_certificates_valid_for(dir, fleet, nodes, routers, DEFAULT_VALIDITY_DAYS)
}

/// How long the certificates `fleet keys` makes are valid (days): ten years.
pub const DEFAULT_VALIDITY_DAYS: i64 = 3650;
/// A certificate that expires sooner than this (days) is warned of at start.
pub const EXPIRY_WARNING_DAYS: i64 = 30;

/// [`make_certificates`], every certificate valid from now for `days`.
pub fn make_certificates_valid_for(
    dir: &Path,
    fleet: &str,
    nodes: &[NodeId],
    routers: &[(String, Vec<IpAddr>)],
    days: i64,
) -> Result<(), IdentityError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let now = time::OffsetDateTime::now_utc();
    // A minute back: a peer whose clock is slightly behind still takes it.
    let (not_before, not_after) = (now - time::Duration::minutes(1), now + time::Duration::days(days));
    let mut ca = CertificateParams::new(Vec::<String>::new()).map_err(pki(dir))?;
    (ca.not_before, ca.not_after) = (not_before, not_after);
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.distinguished_name.push(DnType::CommonName, format!("VLAGuard fleet {fleet} CA"));
    ca.distinguished_name.push(DnType::OrganizationName, format!("vlaguard-{fleet}"));
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    let ca_key = KeyPair::generate().map_err(pki(dir))?;
    let ca_cert = ca.self_signed(&ca_key).map_err(pki(dir))?;
    std::fs::write(dir.join(CA_CERT), ca_cert.pem()).map_err(io(dir))?;
    write_secret(&dir.join(CA_KEY), &ca_key.serialize_pem())?;
    let issuer = Issuer::new(ca, ca_key);
    let mut leaves: Vec<(String, Vec<IpAddr>)> = nodes.iter().map(|n| (common_name(n), Vec::new())).collect();
    leaves.extend(routers.iter().map(|(name, ips)| (format!("router-{name}"), ips.clone())));
    for (name, ips) in leaves {
        let mut p = CertificateParams::new(vec!["localhost".to_owned()]).map_err(pki(dir))?;
        (p.not_before, p.not_after) = (not_before, not_after);
        p.subject_alt_names.push(SanType::IpAddress(IpAddr::from([127, 0, 0, 1])));
        p.subject_alt_names.extend(ips.into_iter().map(SanType::IpAddress));
        p.distinguished_name.push(DnType::CommonName, name.clone());
        p.distinguished_name.push(DnType::OrganizationName, format!("vlaguard-{fleet}"));
        p.is_ca = IsCa::ExplicitNoCa;
        p.use_authority_key_identifier_extension = true;
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth];
        let key = KeyPair::generate().map_err(pki(dir))?;
        let cert = p.signed_by(&key, &issuer).map_err(pki(dir))?;
        let (cert_file, key_file) = cert_files(dir, &name);
        std::fs::write(&cert_file, cert.pem()).map_err(io(&cert_file))?;
        write_secret(&key_file, &key.serialize_pem())?;
    }
    Ok(())
}

/// The router's access control, from the trust file: default deny; every
/// fleet member may subscribe and be delivered to; each may put (and hold
/// a liveliness token) only on the keys the trust file allows it; the
/// world alone answers the control queryable, the operator alone asks it.
/// Routers of the fleet (certificates `router-<name>`, for `routers`) pass
/// everything on: each has filtered what its own clients put.
pub fn acl(trust: &TrustFile, routers: &[String]) -> serde_json::Value {
    let all = format!("{ROOT}/{}/**", trust.fleet);
    let control = format!("{ROOT}/{}/world/control", trust.fleet);
    let cns: Vec<String> = trust.nodes.iter().map(|n| format!("{}-{}", n.role, n.id)).collect();
    let mut rules = vec![
        json!({"id": "listen", "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
               "flows": ["ingress", "egress"], "permission": "allow", "key_exprs": [all]}),
        json!({"id": "deliver", "messages": ["put", "delete", "declare_subscriber", "declare_queryable", "liveliness_token", "query", "reply"],
               "flows": ["egress"], "permission": "allow", "key_exprs": [all]}),
    ];
    let mut policies = vec![json!({"rules": ["listen", "deliver"], "subjects": cns})];
    for (n, cn) in trust.nodes.iter().zip(&cns) {
        let id = format!("publish-{cn}");
        rules.push(json!({"id": id, "messages": ["put", "liveliness_token"], "flows": ["ingress"], "permission": "allow", "key_exprs": n.allow}));
        let mut own = vec![id];
        match n.role {
            crate::Role::World => {
                rules.push(json!({"id": "answer-control", "messages": ["declare_queryable", "reply"], "flows": ["ingress"], "permission": "allow", "key_exprs": [control]}));
                own.push("answer-control".into());
            }
            crate::Role::Operator => {
                rules.push(json!({"id": format!("ask-control-{cn}"), "messages": ["query"], "flows": ["ingress"], "permission": "allow", "key_exprs": [control]}));
                own.push(format!("ask-control-{cn}"));
            }
            _ => {}
        }
        policies.push(json!({"rules": own, "subjects": [cn]}));
    }
    let router_cns: Vec<String> = routers.iter().map(|r| format!("router-{r}")).collect();
    if !router_cns.is_empty() {
        rules.push(json!({"id": "route", "messages": ["put", "delete", "declare_subscriber", "declare_queryable", "query", "reply",
                          "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
                          "flows": ["ingress", "egress"], "permission": "allow", "key_exprs": [all]}));
        policies.push(json!({"rules": ["route"], "subjects": router_cns}));
    }
    let subjects: Vec<serde_json::Value> =
        cns.iter().chain(&router_cns).map(|cn| json!({"id": cn, "cert_common_names": [cn]})).collect();
    json!({"enabled": true, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies})
}

fn read_certificate(path: &Path) -> Result<x509_parser::pem::Pem, IdentityError> {
    let bytes = std::fs::read(path).map_err(io(path))?;
    let field = |message: String| IdentityError::Field { path: path.to_owned(), field: "certificate".into(), message };
    let (_, pem) =
        x509_parser::pem::parse_x509_pem(&bytes).map_err(|e| field(format!("not a PEM certificate: {e}")))?;
    Ok(pem)
}

/// Checks, before a node or router joins, that `dir`'s certificate `name`
/// is what TLS will present for it: issued by this fleet's CA (its
/// organisation is `vlaguard-<fleet>`, its signature verifies under the
/// CA's key), for `name` (common name), and valid now. TLS would refuse a
/// certificate of another fleet at connect time, but a certificate of
/// another node of the same fleet would connect and then be refused by the
/// ACL on every put: a node with the wrong certificate fails at start,
/// naming the file and the field, instead of running deaf. A certificate
/// (or CA) that expires within [`EXPIRY_WARNING_DAYS`] passes, and the
/// warning, naming the file and the date, is returned for the caller to
/// show ([`tls_settings`] logs it; `fleet up` prints it at start).
pub fn check_certificate(dir: &Path, name: &str, fleet: &str) -> Result<Option<String>, IdentityError> {
    let ca_path = dir.join(CA_CERT);
    let (cert_path, _) = cert_files(dir, name);
    let (ca_pem, cert_pem) = (read_certificate(&ca_path)?, read_certificate(&cert_path)?);
    let bad = |path: &Path, field: &str, message: String| IdentityError::Field {
        path: path.to_owned(),
        field: field.into(),
        message,
    };
    let ca = ca_pem.parse_x509().map_err(|e| bad(&ca_path, "certificate", e.to_string()))?;
    let cert = cert_pem.parse_x509().map_err(|e| bad(&cert_path, "certificate", e.to_string()))?;
    let org = |c: &x509_parser::certificate::X509Certificate<'_>| -> Option<String> {
        c.subject().iter_organization().next().and_then(|o| o.as_str().ok()).map(str::to_owned)
    };
    let want_org = format!("vlaguard-{fleet}");
    if org(&ca).as_deref() != Some(want_org.as_str()) {
        return Err(bad(
            &ca_path,
            "subject O",
            format!("the CA is for {:?}, not fleet {fleet:?}", org(&ca).unwrap_or_default()),
        ));
    }
    let cn = cert.subject().iter_common_name().next().and_then(|c| c.as_str().ok()).unwrap_or_default().to_owned();
    if cn != name {
        return Err(bad(&cert_path, "subject CN", format!("the certificate is issued for {cn:?}, not {name:?}")));
    }
    if cert.verify_signature(Some(ca.public_key())).is_err() {
        return Err(bad(&cert_path, "signature", format!("not issued by the fleet CA in {}", ca_path.display())));
    }
    if !cert.validity().is_valid() || !ca.validity().is_valid() {
        return Err(bad(&cert_path, "validity", "the certificate or its CA is expired or not yet valid".into()));
    }
    let soon = time::Duration::days(EXPIRY_WARNING_DAYS);
    let warning = [(&cert_path, &cert), (&ca_path, &ca)].into_iter().find_map(|(path, c)| {
        let left = c.validity().time_to_expiration()?;
        (left < soon).then(|| {
            format!(
                "{}: the certificate expires on {} (in {} days); make new ones with `vlaguard fleet keys`",
                path.display(),
                c.validity().not_after,
                left.whole_days()
            )
        })
    });
    Ok(warning)
}

/// TLS settings for a session in `dir`'s fleet: mutual TLS with `name`'s
/// certificate, verifying peers against the fleet CA. Refuses, naming the
/// file and field, a missing or readable key and a certificate that
/// [`check_certificate`] refuses.
pub fn tls_settings(dir: &Path, name: &str, fleet: &str) -> Result<serde_json::Value, IdentityError> {
    let ca = dir.join(CA_CERT);
    let (cert, key) = cert_files(dir, name);
    for f in [&ca, &cert, &key] {
        if !f.is_file() {
            return Err(IdentityError::Io {
                path: f.clone(),
                message: "missing (make it with `vlaguard fleet keys`)".into(),
            });
        }
    }
    crate::identity::check_private(&key)?;
    if let Some(w) = check_certificate(dir, name, fleet)? {
        tracing::warn!("{w}");
    }
    let s = |p: &Path| p.display().to_string();
    Ok(json!({
        "root_ca_certificate": s(&ca),
        "listen_certificate": s(&cert),
        "listen_private_key": s(&key),
        "connect_certificate": s(&cert),
        "connect_private_key": s(&key),
        "enable_mtls": true,
        "verify_name_on_connect": true,
    }))
}

/// A whole Zenoh router configuration (JSON5, for `zenohd -c`): listens on
/// `listen` (tls/ endpoints), connects to `connect`, mutual TLS with router
/// `name`'s certificate, the ACL from the trust file, multicast scouting off.
pub fn router_config(
    dir: &Path,
    name: &str,
    trust: &TrustFile,
    listen: &[String],
    connect: &[String],
    lease_ms: u64,
) -> Result<String, IdentityError> {
    let config = json!({
        "mode": "router",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": false}, "delay": 0},
        "transport": {"link": {"tls": tls_settings(dir, &format!("router-{name}"), &trust.fleet)?, "tx": {"lease": lease_ms}}},
        "access_control": acl(trust, &[name.to_owned()]),
    });
    serde_json::to_string_pretty(&config)
        .map_err(|e| IdentityError::Io { path: dir.to_owned(), message: e.to_string() })
}

/// A cell's world, for the router's rate caps ([`world_rate_limits`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WorldKeys {
    /// The fleet.
    pub fleet: String,
    /// Robot ids.
    pub robots: Vec<String>,
}

/// The router's ingress caps on the world's per-robot body state and task
/// keys (Zenoh's `downsampling`): at most `max_hz` messages a second per key
/// on each link. The world sends each of these keys one message a tick, and
/// every robot's agent needs both to command the tick the world waits for,
/// so the router has forwarded one before the world sends the next: two
/// honest messages on one key are a round trip through an agent and a
/// physics step apart at the router, never closer than `1 / max_hz` while
/// the world runs slower than `max_hz` ticks a second. A flood on those
/// keys from any other link (an outsider in `--insecure` mode) is cut at
/// the router before it is forwarded, so the subscribers never read the
/// rest. The world's other keys are not capped: an overhead camera's or a
/// robot camera's frames, and the evaluation truth, are sent at priorities
/// below the commands, so two of a key can reach the router close together
/// when the world's lower queues drain late.
pub fn world_rate_limits(worlds: &[WorldKeys], max_hz: f64) -> Result<serde_json::Value, crate::keys::KeyError> {
    let mut keys = Vec::new();
    for world in worlds {
        world_keys(world, &mut keys)?;
    }
    let rules: Vec<serde_json::Value> = keys.iter().map(|k| json!({"key_expr": k.as_str(), "freq": max_hz})).collect();
    Ok(json!([{
        "id": "world-keys",
        "flows": ["ingress"],
        "messages": ["put"],
        "rules": rules,
    }]))
}

fn world_keys(world: &WorldKeys, keys: &mut Vec<crate::keys::Key>) -> Result<(), crate::keys::KeyError> {
    use crate::keys::{key, Topic};
    for r in &world.robots {
        keys.push(key(&world.fleet, Topic::RobotProprio, r)?);
        keys.push(key(&world.fleet, Topic::RobotTask, r)?);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::net::{ZenohConfigBuilder, ZenohMode};

    #[test]
    fn each_robots_body_state_and_task_keys_are_capped_per_link() {
        let cell = WorldKeys { fleet: "f".into(), robots: vec!["r0".into(), "r1".into()] };
        let rules = world_rate_limits(&[cell], 200.0).unwrap();
        let keys: Vec<&str> =
            rules[0]["rules"].as_array().unwrap().iter().map(|r| r["key_expr"].as_str().unwrap()).collect();
        assert_eq!(
            keys,
            [
                "vlaguard/f/robot/r0/proprio",
                "vlaguard/f/robot/r0/task",
                "vlaguard/f/robot/r1/proprio",
                "vlaguard/f/robot/r1/task"
            ]
        );
        assert_eq!(rules[0]["flows"], serde_json::json!(["ingress"]));
        assert!(rules[0]["rules"].as_array().unwrap().iter().all(|r| r["freq"] == 200.0));
        // Zenoh takes it as a router's configuration.
        ZenohConfigBuilder::new(ZenohMode::Router).downsampling(rules).build().unwrap();
    }
}
