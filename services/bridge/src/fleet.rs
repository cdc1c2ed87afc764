//! The fleet: who may talk to whom, and the keys that prove it.
//!
//! A fleet directory (`reckon fleet init DIR`) holds a certificate authority and one key and
//! certificate per member:
//!
//! ```text
//! DIR/fleet.toml                 the members and their roles (what the access rules are made of)
//! DIR/ca.pem                     the fleet's CA certificate (every member trusts it)
//! DIR/ca.key                     the CA's key, 0600: stays on the machine that issues
//! DIR/members/NAME/cert.pem      NAME's certificate: CN = NAME, OU = its role
//! DIR/members/NAME/key.pem       NAME's key, 0600
//! ```
//!
//! A member's Zenoh session uses mutual TLS with its own key and certificate, trusts only the
//! fleet's CA, and enforces the access rules [`robot_acl`] or [`station_acl`] generated from
//! `fleet.toml`: deny by default; a robot sends only under `reckon/<its name>/` and answers only
//! its own `@info`; a station takes samples of robot R only from the certificate named R; a
//! station may put setpoints only under its own name (`reckon/<robot>/control/setpoint/<station>`),
//! so the bridge knows, from the key alone, which authenticated station sent a setpoint; robots
//! never take anything from robots. Which stations may *command* is the bridge's decision
//! ([`Manifest::may_command`]): operators may, observers are refused and counted.
//!
//! Everything here but [`init`] and [`issue`] (which write files) is pure.

use crate::keys::{ALIVE, INFO, ROOT};
use anyhow::{Context, anyhow, bail};
use serde::{Deserialize, Serialize};
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// The manifest's file name in a fleet directory.
pub const MANIFEST: &str = "fleet.toml";
/// The CA certificate's file name.
pub const CA_CERT: &str = "ca.pem";
/// The CA key's file name.
pub const CA_KEY: &str = "ca.key";
/// Where members' keys and certificates are.
pub const MEMBERS: &str = "members";
/// Longest member name (a robot's name is its robot id: 32 bytes at most).
pub const MAX_NAME_LEN: usize = 32;

/// What a member is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// A robot: publishes its own topics, takes setpoints from operators.
    Robot,
    /// A ground station that may command robots.
    Operator,
    /// A ground station that only watches.
    Observer,
}

impl Role {
    /// Its name in the manifest and in certificates (the OU).
    pub fn name(self) -> &'static str {
        match self {
            Role::Robot => "robot",
            Role::Operator => "operator",
            Role::Observer => "observer",
        }
    }

    /// A station (operator or observer).
    pub fn is_station(self) -> bool {
        self != Role::Robot
    }
}

impl std::str::FromStr for Role {
    type Err = String;
    fn from_str(text: &str) -> Result<Self, String> {
        match text {
            "robot" => Ok(Role::Robot),
            "operator" => Ok(Role::Operator),
            "observer" => Ok(Role::Observer),
            other => Err(format!(
                "unknown role {other:?} (robot, operator or observer)"
            )),
        }
    }
}

/// One member of the fleet.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Member {
    /// Its certificate's common name; for a robot, its robot id.
    pub name: String,
    /// What it may do.
    pub role: Role,
}

/// `fleet.toml`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// The fleet's name (the CA's common name is "reckon fleet NAME").
    pub fleet: String,
    /// Every member issued so far.
    #[serde(default, rename = "member")]
    pub members: Vec<Member>,
}

/// A member name: what a robot id may be (letters, digits, '-', '_'; 1 to 32 bytes), so it is
/// one chunk of a key expression and one plain common name.
pub fn validate_name(name: &str) -> Result<(), String> {
    crate::keys::validate_robot_id(name)
}

impl Manifest {
    /// The member called `name`.
    pub fn member(&self, name: &str) -> Option<&Member> {
        self.members.iter().find(|m| m.name == name)
    }

    /// The members with `role`, in the manifest's order.
    pub fn with_role(&self, role: Role) -> impl Iterator<Item = &Member> {
        self.members.iter().filter(move |m| m.role == role)
    }

    /// The stations (operators and observers).
    pub fn stations(&self) -> impl Iterator<Item = &Member> {
        self.members.iter().filter(|m| m.role.is_station())
    }

    /// Whether setpoints from `sender` (the last chunk of the key they came on) are taken.
    pub fn may_command(&self, sender: &str) -> bool {
        self.member(sender)
            .is_some_and(|m| m.role == Role::Operator)
    }

    /// Checks names and uniqueness.
    pub fn check(&self) -> Result<(), String> {
        for (index, member) in self.members.iter().enumerate() {
            validate_name(&member.name).map_err(|e| format!("member {:?}: {e}", member.name))?;
            if self.members[..index].iter().any(|m| m.name == member.name) {
                return Err(format!("member {:?} is listed twice", member.name));
            }
        }
        Ok(())
    }

    /// Parses and checks the text of `fleet.toml`.
    pub fn parse(text: &str) -> Result<Self, String> {
        let manifest: Manifest = toml::from_str(text).map_err(|e| e.to_string())?;
        manifest.check()?;
        Ok(manifest)
    }
}

fn verbatim(robot: &str, last: &str) -> String {
    format!("{ROOT}/{robot}/{last}")
}

/// The key a station puts its setpoints for `robot` on: the topic's key and the station's name.
pub fn command_key(robot: &str, topic: &str, station: &str) -> String {
    format!("{ROOT}/{robot}/{topic}/{station}")
}

/// The station a setpoint came from, out of the key it came on (`…/<topic>/<station>`).
pub fn command_sender<'a>(key: &'a str, robot: &str, topic: &str) -> Option<&'a str> {
    let station = key
        .strip_prefix(ROOT)?
        .strip_prefix('/')?
        .strip_prefix(robot)?
        .strip_prefix('/')?
        .strip_prefix(topic)?
        .strip_prefix('/')?;
    validate_name(station).ok()?;
    Some(station)
}

fn rule(id: &str, flow: &str, messages: &[&str], keys: &[String]) -> serde_json::Value {
    serde_json::json!({
        "id": id,
        "flows": [flow],
        "messages": messages,
        "key_exprs": keys,
        "permission": "allow",
    })
}

fn subject(id: &str, names: &[&str]) -> serde_json::Value {
    serde_json::json!({ "id": id, "cert_common_names": names })
}

/// The interest a station shows in every robot (subscriptions, liveliness, info queries).
fn interest_keys() -> Vec<String> {
    vec![
        format!("{ROOT}/**"),
        verbatim("*", ALIVE),
        verbatim("*", INFO),
    ]
}

/// What robot `robot` itself sends: its samples, its token, its info.
fn own_keys(robot: &str) -> Vec<String> {
    vec![
        format!("{ROOT}/{robot}/**"),
        verbatim(robot, ALIVE),
        verbatim(robot, INFO),
    ]
}

const INTEREST: &[&str] = &[
    "declare_subscriber",
    "declare_liveliness_subscriber",
    "liveliness_query",
    "query",
];
const PUBLISHED: &[&str] = &[
    "put",
    "reply",
    "liveliness_token",
    "declare_queryable",
    "declare_subscriber",
];

fn access_control(
    rules: Vec<serde_json::Value>,
    subjects: Vec<serde_json::Value>,
    policies: Vec<serde_json::Value>,
) -> serde_json::Value {
    serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// The access rules of robot `robot`'s session (Zenoh's `access_control` block), for the
/// command topics `commands` (registry names). Stations see what the robot sends and may ask
/// for its info; each may put on the command topics under its own name only; nothing is taken
/// from other robots.
pub fn robot_acl(manifest: &Manifest, robot: &str, commands: &[&str]) -> serde_json::Value {
    let stations: Vec<&str> = manifest.stations().map(|m| m.name.as_str()).collect();
    let mut rules = vec![
        rule("robot-sends-its-own", "egress", PUBLISHED, &own_keys(robot)),
        rule(
            "stations-show-interest",
            "ingress",
            INTEREST,
            &interest_keys(),
        ),
    ];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    if !stations.is_empty() {
        subjects.push(subject("stations", &stations));
        policies.push(serde_json::json!({
            "id": "stations",
            "rules": ["robot-sends-its-own", "stations-show-interest"],
            "subjects": ["stations"],
        }));
    }
    for station in &stations {
        let keys: Vec<String> = commands
            .iter()
            .map(|topic| command_key(robot, topic, station))
            .collect();
        if keys.is_empty() {
            continue;
        }
        let id = format!("commands-from-{station}");
        rules.push(rule(&id, "ingress", &["put"], &keys));
        subjects.push(subject(&format!("station-{station}"), &[station]));
        policies.push(serde_json::json!({
            "id": id,
            "rules": [id],
            "subjects": [format!("station-{station}")],
        }));
    }
    access_control(rules, subjects, policies)
}

/// The access rules of station `station`'s session: from robot R it takes only what is under
/// `reckon/R/` and signed by the certificate named R; it shows interest in every robot and
/// puts on the command topics under its own name.
pub fn station_acl(manifest: &Manifest, station: &str, commands: &[&str]) -> serde_json::Value {
    let robots: Vec<&str> = manifest
        .with_role(Role::Robot)
        .map(|m| m.name.as_str())
        .collect();
    let mut egress = vec![rule(
        "interest-in-robots",
        "egress",
        INTEREST,
        &interest_keys(),
    )];
    let command_keys: Vec<String> = commands
        .iter()
        .map(|topic| command_key("*", topic, station))
        .collect();
    let mut own_rules = vec!["interest-in-robots".to_string()];
    if !command_keys.is_empty() {
        egress.push(rule("own-commands", "egress", &["put"], &command_keys));
        own_rules.push("own-commands".into());
    }
    let mut rules = egress;
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    if !robots.is_empty() {
        subjects.push(subject("robots", &robots));
        policies.push(serde_json::json!({
            "id": "to-robots",
            "rules": own_rules,
            "subjects": ["robots"],
        }));
    }
    for robot in &robots {
        let id = format!("from-{robot}");
        rules.push(rule(&id, "ingress", PUBLISHED, &own_keys(robot)));
        subjects.push(subject(&format!("robot-{robot}"), &[robot]));
        policies.push(serde_json::json!({
            "id": id,
            "rules": [id],
            "subjects": [format!("robot-{robot}")],
        }));
    }
    access_control(rules, subjects, policies)
}

/// A member's files, as its session uses them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Identity {
    /// The fleet directory.
    pub dir: PathBuf,
    /// The member's name (its certificate's common name).
    pub name: String,
    /// Its role.
    pub role: Role,
    /// The fleet's members.
    pub manifest: Manifest,
}

impl Identity {
    /// The CA certificate.
    pub fn ca(&self) -> PathBuf {
        self.dir.join(CA_CERT)
    }
    /// The member's certificate.
    pub fn cert(&self) -> PathBuf {
        member_dir(&self.dir, &self.name).join("cert.pem")
    }
    /// The member's key.
    pub fn key(&self) -> PathBuf {
        member_dir(&self.dir, &self.name).join("key.pem")
    }

    /// The access rules of this member's session.
    pub fn acl(&self, commands: &[&str]) -> serde_json::Value {
        if self.role == Role::Robot {
            robot_acl(&self.manifest, &self.name, commands)
        } else {
            station_acl(&self.manifest, &self.name, commands)
        }
    }
}

/// The directory of member `name`'s key and certificate.
pub fn member_dir(dir: &Path, name: &str) -> PathBuf {
    dir.join(MEMBERS).join(name)
}

/// Reads `DIR/fleet.toml`.
pub fn read_manifest(dir: &Path) -> anyhow::Result<Manifest> {
    let path = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&path).with_context(|| {
        format!(
            "reading {} (is {} a fleet directory? `reckon fleet init DIR` makes one)",
            path.display(),
            dir.display()
        )
    })?;
    Manifest::parse(&text).map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// A key file must be this user's and private, like ssh's.
fn check_key_file(path: &Path) -> anyhow::Result<()> {
    let meta = std::fs::symlink_metadata(path).with_context(|| format!("{}", path.display()))?;
    if !meta.is_file() {
        bail!("{} is not a regular file", path.display());
    }
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        bail!(
            "{} is readable by others (mode {mode:o}): chmod 600 it, a private key must be",
            path.display()
        );
    }
    Ok(())
}

/// The identity `name` in fleet directory `dir`; `name` = None picks the only member of
/// `want` there whose key is present (a robot passes its robot id).
pub fn identity(dir: &Path, name: Option<&str>, want: &[Role]) -> anyhow::Result<Identity> {
    let manifest = read_manifest(dir)?;
    let member = match name {
        Some(name) => manifest.member(name).cloned().ok_or_else(|| {
            anyhow!(
                "{} has no member {name:?} (`reckon fleet issue … {name}`)",
                dir.join(MANIFEST).display()
            )
        })?,
        None => {
            let held: Vec<&Member> = manifest
                .members
                .iter()
                .filter(|m| want.contains(&m.role))
                .filter(|m| member_dir(dir, &m.name).join("key.pem").exists())
                .collect();
            match held.as_slice() {
                [one] => (*one).clone(),
                [] => bail!(
                    "{} holds no key of a {}: issue one (`reckon fleet issue station NAME --role operator`)",
                    dir.display(),
                    want.iter()
                        .map(|r| r.name())
                        .collect::<Vec<_>>()
                        .join(" or ")
                ),
                many => bail!(
                    "{} holds the keys of {}: say which with --as NAME (or RECKON_FLEET_AS)",
                    dir.display(),
                    many.iter()
                        .map(|m| m.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            }
        }
    };
    if !want.contains(&member.role) {
        bail!(
            "{:?} has the role {} in {}; this needs a {}",
            member.name,
            member.role.name(),
            dir.display(),
            want.iter()
                .map(|r| r.name())
                .collect::<Vec<_>>()
                .join(" or ")
        );
    }
    let identity = Identity {
        dir: dir.to_path_buf(),
        name: member.name,
        role: member.role,
        manifest,
    };
    for path in [identity.ca(), identity.cert()] {
        if !path.is_file() {
            bail!("{} is missing", path.display());
        }
    }
    check_key_file(&identity.key())?;
    Ok(identity)
}

/// Writes `bytes` to a new file `path` with `mode` (never over an existing one).
fn write_new(path: &Path, bytes: &[u8], mode: u32) -> anyhow::Result<()> {
    use std::io::Write;
    let mut file = reckon_kit::paths::no_follow()
        .write(true)
        .create_new(true)
        .mode(mode)
        .open(path)
        .with_context(|| format!("creating {}", path.display()))?;
    // The umask may have taken bits away, never added: set exactly.
    file.set_permissions(std::fs::Permissions::from_mode(mode))?;
    file.write_all(bytes)
        .and_then(|()| file.sync_all())
        .with_context(|| format!("writing {}", path.display()))
}

fn write_manifest(dir: &Path, manifest: &Manifest) -> anyhow::Result<()> {
    let text = toml::to_string(manifest).context("writing the manifest")?;
    let header = "# The fleet's members (`reckon fleet issue` adds them; robots and stations build their\n# access rules from this file: copy it to every member after a change).\n";
    reckon_kit::paths::write_atomic(&dir.join(MANIFEST), format!("{header}{text}").as_bytes())
}

/// Today as (year, month, day), from the system clock.
fn today() -> (i32, u8, u8) {
    let days = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs() / 86_400) as i64;
    civil_from_days(days)
}

/// The proleptic Gregorian date of `days` since 1970-01-01 (Howard Hinnant's algorithm).
fn civil_from_days(days: i64) -> (i32, u8, u8) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u8;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u8;
    let year = (yoe + era * 400 + i64::from(month <= 2)) as i32;
    (year, month, day)
}

/// Validity from yesterday (clocks differ) for `years`.
fn validity(params: &mut rcgen::CertificateParams, years: i32) {
    let (year, month, day) = today();
    let (y0, m0, d0) = if day > 1 {
        (year, month, day - 1)
    } else {
        (year, month, 1)
    };
    params.not_before = rcgen::date_time_ymd(y0, m0, d0);
    // 28th: every month has one.
    params.not_after = rcgen::date_time_ymd(year + years, month, day.min(28));
}

/// `reckon fleet init DIR --name NAME`: a new fleet with its CA, in a new or empty directory.
pub fn init(dir: &Path, fleet: &str) -> anyhow::Result<()> {
    validate_name(fleet).map_err(|e| anyhow!("fleet name: {e}"))?;
    match std::fs::create_dir(dir) {
        Ok(()) => {}
        Err(error) if error.kind() == std::io::ErrorKind::AlreadyExists => {
            if dir.join(MANIFEST).exists() || dir.join(CA_KEY).exists() {
                bail!("{} already holds a fleet", dir.display());
            }
        }
        Err(error) => return Err(error).with_context(|| format!("creating {}", dir.display())),
    }
    std::fs::set_permissions(dir, std::fs::Permissions::from_mode(0o700))
        .with_context(|| format!("making {} private", dir.display()))?;
    let key = rcgen::KeyPair::generate().context("generating the CA key")?;
    let mut params = rcgen::CertificateParams::default();
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, format!("reckon fleet {fleet}"));
    params
        .distinguished_name
        .push(rcgen::DnType::OrganizationName, "reckon");
    params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Constrained(0));
    params.key_usages = vec![
        rcgen::KeyUsagePurpose::KeyCertSign,
        rcgen::KeyUsagePurpose::CrlSign,
        rcgen::KeyUsagePurpose::DigitalSignature,
    ];
    validity(&mut params, 10);
    let cert = params.self_signed(&key).context("signing the CA")?;
    write_new(&dir.join(CA_KEY), key.serialize_pem().as_bytes(), 0o600)?;
    write_new(&dir.join(CA_CERT), cert.pem().as_bytes(), 0o644)?;
    std::fs::create_dir_all(dir.join(MEMBERS))?;
    write_manifest(
        dir,
        &Manifest {
            fleet: fleet.into(),
            members: Vec::new(),
        },
    )
}

/// `reckon fleet issue ROLE NAME`: a key and a certificate for a new member (CN = NAME, OU =
/// role), signed by the fleet's CA, valid for `years`.
pub fn issue(dir: &Path, name: &str, role: Role, years: i32) -> anyhow::Result<PathBuf> {
    validate_name(name).map_err(|e| anyhow!("member name: {e}"))?;
    if !(1..=20).contains(&years) {
        bail!("validity must be 1 to 20 years, got {years}");
    }
    let mut manifest = read_manifest(dir)?;
    if let Some(existing) = manifest.member(name) {
        bail!(
            "{name:?} is already a {} of this fleet (names are unique: a station and a robot cannot share one)",
            existing.role.name()
        );
    }
    check_key_file(&dir.join(CA_KEY))?;
    let ca_key_pem = std::fs::read_to_string(dir.join(CA_KEY))
        .with_context(|| format!("reading {}", dir.join(CA_KEY).display()))?;
    let ca_key = rcgen::KeyPair::from_pem(&ca_key_pem).context("the CA key")?;
    let ca_pem = std::fs::read_to_string(dir.join(CA_CERT))
        .with_context(|| format!("reading {}", dir.join(CA_CERT).display()))?;
    let issuer = rcgen::Issuer::from_ca_cert_pem(&ca_pem, ca_key).context("the CA certificate")?;

    let key = rcgen::KeyPair::generate().context("generating the key")?;
    // The name is also a DNS name, for setups that verify it on connect.
    let mut params = rcgen::CertificateParams::new(vec![name.to_string()])
        .map_err(|e| anyhow!("{name:?} as a subject name: {e}"))?;
    params
        .distinguished_name
        .push(rcgen::DnType::CommonName, name);
    params
        .distinguished_name
        .push(rcgen::DnType::OrganizationalUnitName, role.name());
    params
        .distinguished_name
        .push(rcgen::DnType::OrganizationName, "reckon");
    params.use_authority_key_identifier_extension = true;
    params.key_usages = vec![rcgen::KeyUsagePurpose::DigitalSignature];
    // Every member both listens and connects.
    params.extended_key_usages = vec![
        rcgen::ExtendedKeyUsagePurpose::ServerAuth,
        rcgen::ExtendedKeyUsagePurpose::ClientAuth,
    ];
    validity(&mut params, years);
    let cert = params.signed_by(&key, &issuer).context("signing")?;
    let member = member_dir(dir, name);
    std::fs::create_dir_all(&member).with_context(|| format!("creating {}", member.display()))?;
    std::fs::set_permissions(&member, std::fs::Permissions::from_mode(0o700))?;
    write_new(
        &member.join("key.pem"),
        key.serialize_pem().as_bytes(),
        0o600,
    )?;
    write_new(&member.join("cert.pem"), cert.pem().as_bytes(), 0o644)?;
    manifest.members.push(Member {
        name: name.into(),
        role,
    });
    write_manifest(dir, &manifest)?;
    Ok(member)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fleet() -> Manifest {
        Manifest {
            fleet: "test".into(),
            members: vec![
                Member {
                    name: "r1".into(),
                    role: Role::Robot,
                },
                Member {
                    name: "r2".into(),
                    role: Role::Robot,
                },
                Member {
                    name: "op".into(),
                    role: Role::Operator,
                },
                Member {
                    name: "eye".into(),
                    role: Role::Observer,
                },
            ],
        }
    }

    #[test]
    fn dates_are_civil() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(20_804), (2026, 12, 17));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
    }

    #[test]
    fn command_keys_name_their_sender() {
        let key = command_key("r1", "control/setpoint", "op");
        assert_eq!(key, "reckon/r1/control/setpoint/op");
        assert_eq!(command_sender(&key, "r1", "control/setpoint"), Some("op"));
        assert_eq!(command_sender(&key, "r2", "control/setpoint"), None);
        assert_eq!(
            command_sender("reckon/r1/control/setpoint", "r1", "control/setpoint"),
            None
        );
        assert_eq!(
            command_sender("reckon/r1/control/setpoint/a/b", "r1", "control/setpoint"),
            None
        );
    }

    #[test]
    fn only_operators_command() {
        let fleet = fleet();
        assert!(fleet.may_command("op"));
        assert!(!fleet.may_command("eye"));
        assert!(!fleet.may_command("r2"));
        assert!(!fleet.may_command("stranger"));
    }

    #[test]
    fn manifests_are_checked() {
        assert!(
            Manifest::parse("fleet = \"f\"\n[[member]]\nname = \"a\"\nrole = \"robot\"\n").is_ok()
        );
        let twice = "fleet = \"f\"\n[[member]]\nname = \"a\"\nrole = \"robot\"\n[[member]]\nname = \"a\"\nrole = \"operator\"\n";
        assert!(Manifest::parse(twice).unwrap_err().contains("twice"));
        let bad = "fleet = \"f\"\n[[member]]\nname = \"a/b\"\nrole = \"robot\"\n";
        assert!(Manifest::parse(bad).is_err());
        let role = "fleet = \"f\"\n[[member]]\nname = \"a\"\nrole = \"admin\"\n";
        assert!(Manifest::parse(role).is_err());
    }

    /// Every key a rule of `acl` allows for `subject` (by common name), flow and message.
    fn allowed(acl: &serde_json::Value, name: &str, flow: &str, message: &str) -> Vec<String> {
        let subjects: Vec<&str> = acl["subjects"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|s| {
                s["cert_common_names"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|n| n == name)
            })
            .map(|s| s["id"].as_str().unwrap())
            .collect();
        let mut keys = Vec::new();
        for policy in acl["policies"].as_array().unwrap() {
            let applies = policy["subjects"]
                .as_array()
                .unwrap()
                .iter()
                .any(|s| subjects.contains(&s.as_str().unwrap()));
            if !applies {
                continue;
            }
            for id in policy["rules"].as_array().unwrap() {
                let rule = acl["rules"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .find(|r| r["id"] == *id)
                    .unwrap();
                if rule["flows"].as_array().unwrap().iter().any(|f| f == flow)
                    && rule["messages"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .any(|m| m == message)
                {
                    keys.extend(
                        rule["key_exprs"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .map(|k| k.as_str().unwrap().to_string()),
                    );
                }
            }
        }
        keys.sort();
        keys
    }

    #[test]
    fn a_robot_takes_setpoints_only_from_stations_under_their_own_names() {
        let acl = robot_acl(&fleet(), "r1", &["control/setpoint"]);
        assert_eq!(acl["default_permission"], "deny");
        assert_eq!(acl["enabled"], true);
        assert_eq!(
            allowed(&acl, "op", "ingress", "put"),
            ["reckon/r1/control/setpoint/op"]
        );
        assert_eq!(
            allowed(&acl, "eye", "ingress", "put"),
            ["reckon/r1/control/setpoint/eye"]
        );
        assert!(allowed(&acl, "r2", "ingress", "put").is_empty());
        assert!(allowed(&acl, "r2", "egress", "put").is_empty());
        assert!(allowed(&acl, "stranger", "ingress", "query").is_empty());
        // It sends only its own.
        assert_eq!(
            allowed(&acl, "op", "egress", "put"),
            ["reckon/r1/**", "reckon/r1/@alive", "reckon/r1/@info"]
        );
        assert_eq!(
            allowed(&acl, "eye", "egress", "reply"),
            ["reckon/r1/**", "reckon/r1/@alive", "reckon/r1/@info"]
        );
    }

    #[test]
    fn a_station_takes_robot_r_only_from_the_certificate_named_r() {
        let acl = station_acl(&fleet(), "op", &["control/setpoint"]);
        assert_eq!(
            allowed(&acl, "r1", "ingress", "put"),
            ["reckon/r1/**", "reckon/r1/@alive", "reckon/r1/@info"]
        );
        assert_eq!(
            allowed(&acl, "r2", "ingress", "liveliness_token"),
            ["reckon/r2/**", "reckon/r2/@alive", "reckon/r2/@info"]
        );
        // Other stations give it nothing: a station cannot pose as a robot.
        assert!(allowed(&acl, "eye", "ingress", "liveliness_token").is_empty());
        assert!(allowed(&acl, "eye", "ingress", "put").is_empty());
        assert_eq!(
            allowed(&acl, "r1", "egress", "put"),
            ["reckon/*/control/setpoint/op"]
        );
    }

    #[test]
    fn init_and_issue_write_private_keys_and_refuse_duplicates() {
        let dir = std::env::temp_dir().join(format!("reckon-fleet-unit-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        init(&dir, "unit").unwrap();
        assert!(
            init(&dir, "unit")
                .unwrap_err()
                .to_string()
                .contains("already")
        );
        let member = issue(&dir, "r1", Role::Robot, 2).unwrap();
        issue(&dir, "op", Role::Operator, 2).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&member.join("key.pem")), 0o600);
        assert_eq!(mode(&dir.join(CA_KEY)), 0o600);
        assert_eq!(mode(&dir), 0o700);
        let error = issue(&dir, "r1", Role::Operator, 2).unwrap_err();
        assert!(error.to_string().contains("already a robot"), "{error}");
        let identity = identity(&dir, Some("r1"), &[Role::Robot]).unwrap();
        assert_eq!(identity.role, Role::Robot);
        let station = super::identity(&dir, None, &[Role::Operator, Role::Observer]).unwrap();
        assert_eq!(station.name, "op");
        let wrong = super::identity(&dir, Some("op"), &[Role::Robot]).unwrap_err();
        assert!(wrong.to_string().contains("role operator"), "{wrong}");
        std::fs::set_permissions(
            member.join("key.pem"),
            std::fs::Permissions::from_mode(0o644),
        )
        .unwrap();
        let open = super::identity(&dir, Some("r1"), &[Role::Robot]).unwrap_err();
        assert!(open.to_string().contains("chmod 600"), "{open}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
