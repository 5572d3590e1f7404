//! Checks `fleet up` makes before it starts anything: what the fleet's
//! TLS would refuse, or a node would learn only after it starts, is said
//! at once, naming the file or the flag.

use std::path::Path;

use crate::config::FleetConfig;
use crate::error::{FleetError, Result};
use crate::router::ROUTER_ID;
use vlaguard_node::LinkSecurity;
use vlaguard_protocol::transport;

/// Every certificate a secure fleet's nodes and router will present, checked
/// before anything starts: one the fleet's TLS would refuse fails here,
/// naming the file and field, instead of in one node's log; certificates
/// about to expire are said at start, with the date, so a rotation is not
/// learnt from a fleet that stopped joining.
pub(crate) fn check_certificates(cfg: &FleetConfig, keys_dir: &Path) -> Result<()> {
    let mut names: Vec<String> = cfg.nodes().iter().map(transport::common_name).collect();
    names.push(format!("router-{ROUTER_ID}"));
    let mut expiring = Vec::new();
    for name in &names {
        if let Some(warning) = transport::check_certificate(keys_dir, name, &cfg.name)? {
            expiring.push(warning);
        }
    }
    if let Some(first) = expiring.first() {
        let others = match expiring.len() {
            1 => String::new(),
            n => format!(
                " ({n} of the fleet's {} certificates expire within {} days)",
                names.len(),
                transport::EXPIRY_WARNING_DAYS
            ),
        };
        println!("WARNING: {first}{others}");
    }
    Ok(())
}

/// A router that joins others (`net.connect`) under mutual TLS must hold a
/// certificate their CA signed: throwaway keys, made per run, are not, and
/// neither are the key folders of two cells (one CA each). Refused before
/// anything starts, rather than a router that retries its link for ever.
pub(crate) fn check_router_links(cfg: &FleetConfig, keys: Option<&Path>, security: LinkSecurity) -> Result<()> {
    if security.is_secure() && keys.is_none() && !cfg.net.connect.is_empty() {
        return Err(FleetError::Invalid(format!(
            "fleet {:?}: net.connect joins its router to {} over mutual TLS, which needs both routers' certificates \
             from one fleet CA, and throwaway keys (no --keys) are this run's own; make the keys once with \
             `vlaguard fleet keys` and give them to every router with --keys (cells have a CA each: linked cells \
             run --insecure)",
            cfg.name,
            cfg.net.connect.join(", ")
        )));
    }
    Ok(())
}
