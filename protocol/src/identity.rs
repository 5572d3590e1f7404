//! Fleet identity: an ed25519 key pair per node and the public *trust file*
//! that says, for each node, its role, its public key and the key
//! expressions it may publish on.
//!
//! A receiver believes an envelope only when the trust file lists its sender
//! under that role, its signature verifies with that node's key, and the key
//! it arrived on is one the node may use. The same allow-lists become the
//! router's ACL, so the network and every node enforce one policy.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use ed25519_dalek::pkcs8::{DecodePrivateKey, EncodePrivateKey};
use ed25519_dalek::{SigningKey, VerifyingKey};
use serde::{Deserialize, Serialize};
use zenoh::key_expr::OwnedKeyExpr;

use crate::envelope::{NodeId, Role};
use crate::keys::{self, ROOT};

/// Errors loading or making keys and trust files; each names the file and, where it can, the field.
#[derive(Debug, thiserror::Error)]
pub enum IdentityError {
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    /// A private key file others can read.
    #[error("private key {path} is readable by group or others (mode {mode:o}): run chmod 600 on it")]
    KeyReadable { path: PathBuf, mode: u32 },
    /// A file that does not parse, or a field out of range.
    #[error("{path}: field `{field}`: {message}")]
    Field { path: PathBuf, field: String, message: String },
    /// A trust file that does not list this node as it claims to be.
    #[error("trust file {path} does not list {node}")]
    NotListed { path: PathBuf, node: NodeId },
    /// Randomness unavailable.
    #[error("no randomness for key generation: {0}")]
    Random(String),
}

fn io(path: &Path) -> impl Fn(std::io::Error) -> IdentityError + '_ {
    move |e| IdentityError::Io { path: path.to_owned(), message: e.to_string() }
}

/// One node's line in the trust file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrustEntry {
    /// Node id (a key chunk).
    pub id: String,
    /// The role it plays.
    pub role: Role,
    /// Its ed25519 public key, 64 hex digits.
    pub public_key: String,
    /// Key expressions it may publish on (and declare liveliness or queryables on).
    pub allow: Vec<String>,
}

/// The public trust file of a fleet (`trust.toml`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrustFile {
    /// The fleet it is for.
    pub fleet: String,
    /// Every node of the fleet.
    #[serde(rename = "node")]
    pub nodes: Vec<TrustEntry>,
}

/// The key expressions a node of `role` called `id` may publish on: its own
/// keys only (the world publishes for every robot and camera).
pub fn allowed_keys(fleet: &str, role: Role, id: &str) -> Vec<String> {
    let base = format!("{ROOT}/{fleet}");
    let mut allow = vec![format!("{base}/health/{role}/{id}"), format!("{base}/alive/{role}/{id}")];
    match role {
        Role::World => allow.extend(
            ["robot/*/frame", "robot/*/proprio", "robot/*/task", "camera/*/frame", "eval/**", "world/control"]
                .map(|k| format!("{base}/{k}")),
        ),
        Role::Agent => allow.extend(
            [format!("robot/{id}/command"), format!("agent/{id}/intent"), format!("agent/{id}/attention")]
                .map(|k| format!("{base}/{k}")),
        ),
        Role::Observer => allow.push(format!("{base}/observer/{id}/evidence")),
        Role::Consensus => {
            allow.extend(["verdict/*", "scene/*"].map(|k| format!("{base}/{k}")));
            allow.push(format!("{base}/judged/{id}"));
        }
        Role::Operator => allow.push(format!("{base}/world/control")),
        Role::Verifier => allow.push(format!("{base}/verifier/{id}/findings")),
    }
    allow
}

/// A node's private identity: who it is and the key it signs with.
#[derive(Clone)]
pub struct NodeKey {
    /// The node.
    pub node: NodeId,
    /// Its signing key.
    pub signing: SigningKey,
}

impl std::fmt::Debug for NodeKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "NodeKey({})", self.node) // never the secret
    }
}

impl NodeKey {
    /// A fresh random key for `node`.
    pub fn generate(node: NodeId) -> Result<Self, IdentityError> {
        let mut secret = [0u8; 32];
        getrandom::getrandom(&mut secret).map_err(|e| IdentityError::Random(e.to_string()))?;
        Ok(Self { node, signing: SigningKey::from_bytes(&secret) })
    }

    /// The file a key directory keeps `node`'s private key in.
    pub fn file_name(node: &NodeId) -> String {
        format!("{}-{}.key", node.role, node.id)
    }

    /// Loads `node`'s PKCS#8 PEM private key; refuses a file group or others can read.
    pub fn load(path: &Path, node: NodeId) -> Result<Self, IdentityError> {
        check_private(path)?;
        let pem = std::fs::read_to_string(path).map_err(io(path))?;
        let signing = SigningKey::from_pkcs8_pem(&pem).map_err(|e| IdentityError::Field {
            path: path.to_owned(),
            field: "PRIVATE KEY".into(),
            message: e.to_string(),
        })?;
        Ok(Self { node, signing })
    }

    /// Writes the private key as PKCS#8 PEM, mode 0600.
    pub fn save(&self, path: &Path) -> Result<(), IdentityError> {
        use std::io::Write;
        use std::os::unix::fs::OpenOptionsExt;
        let pem = self
            .signing
            .to_pkcs8_pem(Default::default())
            .map_err(|e| IdentityError::Io { path: path.to_owned(), message: e.to_string() })?;
        let mut f = std::fs::OpenOptions::new()
            .write(true)
            .create(true)
            .truncate(true)
            .mode(0o600)
            .open(path)
            .map_err(io(path))?;
        f.write_all(pem.as_bytes()).map_err(io(path))
    }

    /// The trust-file line for this node.
    pub fn trust_entry(&self, fleet: &str) -> TrustEntry {
        TrustEntry {
            id: self.node.id.clone(),
            role: self.node.role,
            public_key: hex::encode(self.signing.verifying_key().as_bytes()),
            allow: allowed_keys(fleet, self.node.role, &self.node.id),
        }
    }
}

/// Refuses a private key file that group or others can read.
pub fn check_private(path: &Path) -> Result<(), IdentityError> {
    use std::os::unix::fs::PermissionsExt;
    let meta = std::fs::metadata(path).map_err(io(path))?;
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(IdentityError::KeyReadable { path: path.to_owned(), mode });
    }
    Ok(())
}

/// One trusted node, parsed.
#[derive(Debug, Clone)]
pub struct Trusted {
    /// Its public key.
    pub key: VerifyingKey,
    /// Where it may publish.
    pub allow: Vec<OwnedKeyExpr>,
}

/// The trust file, parsed for receivers: who signs what.
#[derive(Debug, Clone)]
pub struct TrustStore {
    /// The fleet.
    pub fleet: String,
    nodes: BTreeMap<NodeId, Trusted>,
}

impl TrustStore {
    /// Parses a trust file (`path` names it in errors); `fleet`, when given, must match.
    pub fn from_file(file: &TrustFile, path: &Path, fleet: Option<&str>) -> Result<Self, IdentityError> {
        let field = |field: String, message: String| IdentityError::Field { path: path.to_owned(), field, message };
        keys::validate_fleet(&file.fleet).map_err(|e| field("fleet".into(), e.to_string()))?;
        if let Some(f) = fleet {
            if f != file.fleet {
                return Err(field("fleet".into(), format!("is {:?} but this fleet is {f:?}", file.fleet)));
            }
        }
        let mut nodes = BTreeMap::new();
        for (i, e) in file.nodes.iter().enumerate() {
            let at = |f: &str| format!("node[{i}].{f}");
            keys::validate_chunk("id", &e.id).map_err(|x| field(at("id"), x.to_string()))?;
            let bytes: [u8; 32] = hex::decode(&e.public_key)
                .ok()
                .and_then(|b| b.try_into().ok())
                .ok_or_else(|| field(at("public_key"), "is not 64 hex digits".into()))?;
            let key = VerifyingKey::from_bytes(&bytes).map_err(|x| field(at("public_key"), x.to_string()))?;
            let prefix = format!("{ROOT}/{}/", file.fleet);
            let mut allow = Vec::new();
            for k in &e.allow {
                if !k.starts_with(&prefix) {
                    return Err(field(at("allow"), format!("{k:?} is outside the fleet's keys ({prefix}**)")));
                }
                allow.push(
                    OwnedKeyExpr::autocanonize(k.clone()).map_err(|x| field(at("allow"), format!("{k:?}: {x}")))?,
                );
            }
            let id = NodeId { role: e.role, id: e.id.clone() };
            if nodes.insert(id.clone(), Trusted { key, allow }).is_some() {
                return Err(field(at("id"), format!("{id} is listed twice")));
            }
        }
        Ok(Self { fleet: file.fleet.clone(), nodes })
    }

    /// Reads and parses `path`.
    pub fn load(path: &Path, fleet: Option<&str>) -> Result<Self, IdentityError> {
        let text = std::fs::read_to_string(path).map_err(io(path))?;
        let file: TrustFile = toml::from_str(&text).map_err(|e| IdentityError::Field {
            path: path.to_owned(),
            field: e.span().map(|s| format!("at byte {}", s.start)).unwrap_or_else(|| "?".into()),
            message: e.message().to_owned(),
        })?;
        Self::from_file(&file, path, fleet)
    }

    /// The trusted node `node`, if listed.
    pub fn get(&self, node: &NodeId) -> Option<&Trusted> {
        self.nodes.get(node)
    }

    /// Every trusted node of `role`.
    pub fn of_role(&self, role: Role) -> impl Iterator<Item = &NodeId> {
        self.nodes.keys().filter(move |n| n.role == role)
    }

    /// Checks that `key` is listed for its node with the same public key
    /// (a node refuses to start under a trust file that does not know it).
    pub fn check_listed(&self, key: &NodeKey, path: &Path) -> Result<(), IdentityError> {
        match self.nodes.get(&key.node) {
            Some(t) if t.key == key.signing.verifying_key() => Ok(()),
            Some(_) => Err(IdentityError::Field {
                path: path.to_owned(),
                field: format!("node {}.public_key", key.node),
                message: "does not match this node's private key".into(),
            }),
            None => Err(IdentityError::NotListed { path: path.to_owned(), node: key.node.clone() }),
        }
    }
}

/// A whole fleet's identities: every node's private key and the trust file.
/// `vlaguard fleet keys` writes it; in-process meshes make one in memory.
#[derive(Debug, Clone)]
pub struct FleetIdentity {
    /// The public trust file.
    pub trust: TrustFile,
    /// Every node's private key.
    pub keys: Vec<NodeKey>,
}

/// The trust file's name in a key directory.
pub const TRUST_FILE: &str = "trust.toml";

impl FleetIdentity {
    /// Fresh keys for `nodes` of `fleet`.
    pub fn generate(fleet: &str, nodes: &[NodeId]) -> Result<Self, IdentityError> {
        let keys = nodes.iter().map(|n| NodeKey::generate(n.clone())).collect::<Result<Vec<_>, _>>()?;
        let trust = TrustFile { fleet: fleet.to_owned(), nodes: keys.iter().map(|k| k.trust_entry(fleet)).collect() };
        Ok(Self { trust, keys })
    }

    /// The parsed trust store.
    pub fn store(&self) -> Result<TrustStore, IdentityError> {
        TrustStore::from_file(&self.trust, Path::new("<in memory>"), None)
    }

    /// `node`'s private key.
    pub fn key(&self, node: &NodeId) -> Option<&NodeKey> {
        self.keys.iter().find(|k| &k.node == node)
    }

    /// Writes every private key (0600) and the trust file into `dir`.
    pub fn write(&self, dir: &Path) -> Result<(), IdentityError> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        for k in &self.keys {
            k.save(&dir.join(NodeKey::file_name(&k.node)))?;
        }
        let path = dir.join(TRUST_FILE);
        let text = toml::to_string_pretty(&self.trust)
            .map_err(|e| IdentityError::Io { path: path.clone(), message: e.to_string() })?;
        std::fs::write(&path, text).map_err(io(&path))
    }
}

/// What a node loads at start from a key directory: its own key and the trust store, checked against each other.
pub fn load_node(dir: &Path, node: &NodeId, fleet: &str) -> Result<(NodeKey, TrustStore), IdentityError> {
    let trust_path = dir.join(TRUST_FILE);
    let trust = TrustStore::load(&trust_path, Some(fleet))?;
    let key = NodeKey::load(&dir.join(NodeKey::file_name(node)), node.clone())?;
    trust.check_listed(&key, &trust_path)?;
    Ok((key, trust))
}
