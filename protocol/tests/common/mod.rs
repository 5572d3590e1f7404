//! What the loopback runtime tests share: agent r0 and observer o0 of one
//! fleet, and two Zenoh peers linked on loopback.

use std::sync::Arc;

use vlaguard_protocol::*;
use zenoh::Wait;

/// r0 (the sender) and o0 (the receiver) of `fleet`, with their keys.
pub fn sender_and_receiver(fleet: &str) -> (NodeIdentity, NodeIdentity) {
    let nodes = [NodeId::new(Role::Agent, "r0"), NodeId::new(Role::Observer, "o0")];
    let id = FleetIdentity::generate(fleet, &nodes).unwrap();
    let trust = Arc::new(id.store().unwrap());
    let who = |n: &NodeId| NodeIdentity { key: id.key(n).unwrap().clone(), trust: trust.clone() };
    (who(&nodes[0]), who(&nodes[1]))
}

/// A peer listening on a free loopback port, and a second connected to it.
pub fn linked_peers() -> (zenoh::Session, zenoh::Session) {
    let a = ZenohConfigBuilder::new(ZenohMode::Peer).listen("tcp/127.0.0.1:0").build().unwrap();
    let a = zenoh::open(a).wait().unwrap();
    let locator =
        a.info().locators().wait().into_iter().map(|l| l.to_string()).find(|l| l.starts_with("tcp/")).unwrap();
    let b = zenoh::open(ZenohConfigBuilder::new(ZenohMode::Peer).connect(locator).build().unwrap()).wait().unwrap();
    (a, b)
}
