//! The S3 API servers the bucket tests run against, and how florarch reaches them, each on
//! a free port of 127.0.0.1:
//!
//! - moto in server mode (moto_server of the venv of tests/tools/requirements-scaleout.txt,
//!   see common::scaleout_python), started through tests/tools/moto_atomic.py, which makes
//!   its conditional writes atomic as S3's are: every bucket test;
//! - Garage 2.5.0, a real S3 server labs self-host (one node; `FLORARCH_GARAGE` names its
//!   binary, which `tests/run.sh --stress` builds once into the tools cache), whose
//!   conditional writes are not atomic: the tests of `garage.rs`, in the stress tier.

use crate::common::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// Which server a [`Server`] runs, and how to start it again after a kill.
enum Kind {
    Moto,
    Garage { bin: PathBuf, config: PathBuf },
}

/// An S3 server on a free port; killed when dropped.
pub(super) struct Server {
    child: Child,
    kind: Kind,
    pub(super) port: u16,
    pub(super) python: PathBuf,
    pub(super) region: String,
    pub(super) key: String,
    pub(super) secret: String,
    /// Garage's configuration, metadata and data, removed when dropped (None: moto, which
    /// keeps all in memory).
    _files: Option<tempfile::TempDir>,
}

pub(super) fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// moto_server with its conditional writes made atomic, as S3's are (see the script).
fn spawn_moto(python: &Path, port: u16, auth_free: Option<u32>) -> Child {
    let server = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/tools/moto_atomic.py");
    let mut cmd = Command::new(python);
    cmd.arg(&server)
        .args(["-H", "127.0.0.1", "-p", &port.to_string()])
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    if let Some(n) = auth_free {
        cmd.env("INITIAL_NO_AUTH_ACTION_COUNT", n.to_string());
    }
    let child = cmd
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e}", server.display()));
    wait_for_port(port, "moto");
    child
}

/// Garage's server on `config`, its output appended to server.log beside it.
fn spawn_garage(bin: &Path, config: &Path) -> Child {
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(config.with_file_name("server.log"))
        .unwrap();
    Command::new(bin)
        .arg("-c")
        .arg(config)
        .arg("server")
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .unwrap_or_else(|e| panic!("{}: {e}", bin.display()))
}

fn wait_for_port(port: u16, what: &str) {
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "{what} did not start"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

impl Server {
    /// moto. `auth_free`: the number of first requests it serves without checking
    /// credentials (None: it never checks them).
    pub(super) fn moto(auth_free: Option<u32>) -> Server {
        Server::moto_with(auth_free, None)
    }

    /// moto on `port` (that of a killed one, say).
    pub(super) fn moto_on(port: u16) -> Server {
        Server::moto_with(None, Some(port))
    }

    fn moto_with(auth_free: Option<u32>, port: Option<u16>) -> Server {
        let python = PathBuf::from(scaleout_python());
        let port = port.unwrap_or_else(free_port);
        let child = spawn_moto(&python, port, auth_free);
        Server {
            child,
            kind: Kind::Moto,
            port,
            python,
            region: "us-east-1".into(),
            key: "test".into(),
            secret: "test".into(),
            _files: None,
        }
    }

    /// moto checking credentials, with a bucket `lab`: this server's key and secret are an
    /// IAM user's allowed S3, made by its first requests (which moto lets through).
    pub(super) fn moto_checking_credentials() -> Server {
        let mut strict = Server::moto(Some(4));
        let keys = strict.boto(
            "iam = boto3.client('iam', **kw)\niam.create_user(UserName='lab')\niam.put_user_policy(UserName='lab', PolicyName='s3', PolicyDocument='{\"Version\": \"2012-10-17\", \"Statement\": [{\"Effect\": \"Allow\", \"Action\": \"s3:*\", \"Resource\": \"*\"}]}')\nk = iam.create_access_key(UserName='lab')['AccessKey']\nboto3.client('s3', **kw).create_bucket(Bucket='lab')\nprint(k['AccessKeyId'], k['SecretAccessKey'])",
        );
        let (id, secret) = keys.trim().split_once(' ').unwrap();
        strict.key = id.into();
        strict.secret = secret.into();
        strict
    }

    /// Whether this server's creates (`If-None-Match: *`) are atomic, as S3's: moto's (made
    /// so by moto_atomic.py) are, Garage 2.5.0's are not.
    pub(super) fn atomic_creates(&self) -> bool {
        matches!(self.kind, Kind::Moto)
    }

    /// A one-node Garage (sqlite metadata, in a folder of its own) with a bucket `lab` and a
    /// key that may read and write it.
    pub(super) fn garage() -> Server {
        let bin = std::env::var("FLORARCH_GARAGE").unwrap_or_else(|_| {
            panic!("FLORARCH_GARAGE is not set: run the stress tier with `bash tests/run.sh --stress`, which builds Garage 2.5.0 once")
        });
        let dir = tempfile::tempdir().unwrap();
        let (port, rpc) = (free_port(), free_port());
        let config = dir.path().join("garage.toml");
        let rpc_secret: String = (0u32..32)
            .map(|i| format!("{:02x}", (i * 37 + 11) % 256))
            .collect();
        std::fs::write(
            &config,
            format!(
                "metadata_dir = \"{d}/meta\"\ndata_dir = \"{d}/data\"\ndb_engine = \"sqlite\"\nreplication_factor = 1\nrpc_bind_addr = \"127.0.0.1:{rpc}\"\nrpc_public_addr = \"127.0.0.1:{rpc}\"\nrpc_secret = \"{rpc_secret}\"\n\n[s3_api]\ns3_region = \"garage\"\napi_bind_addr = \"127.0.0.1:{port}\"\n",
                d = dir.path().display()
            ),
        )
        .unwrap();
        let child = spawn_garage(Path::new(&bin), &config);
        wait_for_port(rpc, "garage");
        // Each command again until the node answers it (it starts in the background).
        let garage = |args: &[&str]| -> String {
            let start = Instant::now();
            loop {
                let o = Command::new(&bin)
                    .arg("-c")
                    .arg(&config)
                    .args(args)
                    .output()
                    .unwrap();
                if o.status.success() {
                    return stdout(&o);
                }
                assert!(
                    start.elapsed() < Duration::from_secs(30),
                    "garage {args:?}: {}",
                    stderr(&o)
                );
                std::thread::sleep(Duration::from_millis(200));
            }
        };
        let node = garage(&["node", "id", "-q"]);
        let node = node.trim().split('@').next().unwrap().to_string();
        garage(&["layout", "assign", "-z", "dc1", "-c", "1G", &node]);
        garage(&["layout", "apply", "--version", "1"]);
        garage(&["bucket", "create", "lab"]);
        let made = garage(&["key", "create", "florarch-tests"]);
        let field = |name: &str| {
            made.lines()
                .find_map(|l| l.trim().strip_prefix(name))
                .map(|v| v.trim_start_matches(':').trim().to_string())
                .unwrap_or_else(|| panic!("garage key create printed no {name}: {made}"))
        };
        let (key, secret) = (field("Key ID"), field("Secret key"));
        garage(&[
            "bucket", "allow", "--read", "--write", "--owner", "lab", "--key", &key,
        ]);
        wait_for_port(port, "garage's S3 API");
        let server = Server {
            child,
            kind: Kind::Garage {
                bin: bin.into(),
                config,
            },
            port,
            python: PathBuf::from(scaleout_python()),
            region: "garage".into(),
            key,
            secret,
            _files: Some(dir),
        };
        server.wait_until_lab_is_usable();
        server
    }

    fn wait_until_lab_is_usable(&self) {
        let start = Instant::now();
        while let Err(e) = self.try_boto("boto3.client('s3', **kw).list_objects_v2(Bucket='lab')") {
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "bucket lab is not usable: {e}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Every object of `bucket`, saved under `dir` by key (a server's state, to give to the
    /// one started after it is killed: moto keeps its buckets in memory only).
    fn save(&self, bucket: &str, dir: &Path) {
        self.boto(&format!(
            "import os\ns3 = boto3.client('s3', **kw)\nfor page in s3.get_paginator('list_objects_v2').paginate(Bucket='{bucket}'):\n    for o in page.get('Contents', []):\n        p = os.path.join('{dir}', o['Key'])\n        os.makedirs(os.path.dirname(p), exist_ok=True)\n        open(p, 'wb').write(s3.get_object(Bucket='{bucket}', Key=o['Key'])['Body'].read())",
            dir = dir.display()
        ));
    }

    /// Bucket `bucket` made anew from what [`Server::save`] saved under `dir`.
    fn restore(&self, bucket: &str, dir: &Path) {
        self.boto(&format!(
            "import os\ns3 = boto3.client('s3', **kw)\ns3.create_bucket(Bucket='{bucket}')\nfor root, _, files in os.walk('{dir}'):\n    for f in files:\n        p = os.path.join(root, f)\n        s3.put_object(Bucket='{bucket}', Key=os.path.relpath(p, '{dir}'), Body=open(p, 'rb').read())",
            dir = dir.display()
        ));
    }

    /// SIGKILL, as a crashed server.
    pub(super) fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// [`Server::kill`], keeping what a crashed store keeps: moto holds its buckets in memory
    /// only, so its bucket `lab` is first saved under `keep`, for [`Server::start_again`] to
    /// give to the server started after it (the caller sees to it that nothing is in flight);
    /// Garage keeps its objects on disk.
    pub(super) fn crash(&mut self, keep: &Path) {
        if self.atomic_creates() {
            self.save("lab", keep);
        }
        self.kill();
    }

    /// The crashed server started again on its port, with the bucket `lab` it held.
    pub(super) fn start_again(&mut self, keep: &Path) {
        match &self.kind {
            Kind::Moto => {
                self.child = spawn_moto(&self.python, self.port, None);
                self.restore("lab", keep);
            }
            Kind::Garage { bin, config } => {
                self.child = spawn_garage(bin, config);
                wait_for_port(self.port, "garage's S3 API");
                self.wait_until_lab_is_usable();
            }
        }
    }

    pub(super) fn endpoint(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// Runs a Python script with boto3 against this server; its stdout.
    pub(super) fn boto(&self, script: &str) -> String {
        self.try_boto(script)
            .unwrap_or_else(|e| panic!("boto3: {e}"))
    }

    fn try_boto(&self, script: &str) -> Result<String, String> {
        let o = Command::new(&self.python)
            .arg("-c")
            .arg(format!(
                "import boto3, sys\nkw = dict(endpoint_url='{}', region_name='{}', aws_access_key_id='{}', aws_secret_access_key='{}')\n{script}",
                self.endpoint(),
                self.region,
                self.key,
                self.secret
            ))
            .output()
            .unwrap();
        if o.status.success() {
            Ok(stdout(&o))
        } else {
            Err(stderr(&o))
        }
    }

    /// Puts `bytes` at `key` of `bucket`, over what is there (a change behind florarch's back).
    pub(super) fn put(&self, bucket: &str, key: &str, bytes: &[u8]) {
        let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        self.boto(&format!(
            "boto3.client('s3', **kw).put_object(Bucket='{bucket}', Key='{key}', Body=bytes.fromhex('{hex}'))"
        ));
    }

    /// Deletes `key` of `bucket`.
    pub(super) fn delete(&self, bucket: &str, key: &str) {
        self.boto(&format!(
            "boto3.client('s3', **kw).delete_object(Bucket='{bucket}', Key='{key}')"
        ));
    }

    pub(super) fn create_bucket(&self, bucket: &str) {
        self.boto(&format!(
            "boto3.client('s3', **kw).create_bucket(Bucket='{bucket}')"
        ));
    }

    /// The keys under `prefix` in `bucket`.
    pub(super) fn keys(&self, bucket: &str, prefix: &str) -> Vec<String> {
        let out = self.boto(&format!(
            "s3 = boto3.client('s3', **kw)\nfor page in s3.get_paginator('list_objects_v2').paginate(Bucket='{bucket}', Prefix='{prefix}'):\n    for o in page.get('Contents', []): print(o['Key'])"
        ));
        out.lines().map(String::from).collect()
    }

    /// The bytes of object `key` in `bucket`.
    pub(super) fn object(&self, bucket: &str, key: &str) -> Vec<u8> {
        let hex = self.boto(&format!(
            "print(boto3.client('s3', **kw).get_object(Bucket='{bucket}', Key='{key}')['Body'].read().hex())"
        ));
        (0..hex.trim().len())
            .step_by(2)
            .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
            .collect()
    }
}

/// The mirror a client keeps of `s3://BUCKET/PREFIX` (as florarch places it:
/// `mirrors/s3/<endpoint host_port>/BUCKET/PREFIX` under `FLORARCH_CACHE_DIR`).
pub(super) fn mirror_of(client: &Client, url: &str) -> PathBuf {
    let endpoint = client
        .endpoint
        .trim_start_matches("http://")
        .replace(':', "_");
    client
        .cache
        .join("mirrors/s3")
        .join(endpoint)
        .join(url.strip_prefix("s3://").unwrap())
}

/// A moto server with a bucket `lab`, and a folder for the test's mirrors and files.
pub(super) fn bucket() -> (Server, tempfile::TempDir) {
    let moto = Server::moto(None);
    moto.create_bucket("lab");
    (moto, tempfile::tempdir().unwrap())
}

/// A Garage server with a bucket `lab`, and a folder for the test's mirrors and files.
pub(super) fn garage_bucket() -> (Server, tempfile::TempDir) {
    (Server::garage(), tempfile::tempdir().unwrap())
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// How florarch reaches a bucket: endpoint, credentials, and this process's mirror folder.
#[derive(Clone)]
pub(super) struct Client {
    pub(super) endpoint: String,
    pub(super) key: String,
    pub(super) secret: String,
    pub(super) region: String,
    pub(super) cache: PathBuf,
    /// More variables of every command (a mirror's size limit, say).
    pub(super) env: Vec<(String, String)>,
}

impl Client {
    pub(super) fn new(server: &Server, cache: &Path) -> Client {
        Client {
            endpoint: server.endpoint(),
            key: server.key.clone(),
            secret: server.secret.clone(),
            region: server.region.clone(),
            cache: cache.to_path_buf(),
            env: Vec::new(),
        }
    }

    /// This client with `var=value` set for its commands.
    pub(super) fn with_env(&self, var: &str, value: &str) -> Client {
        let mut c = self.clone();
        c.env.push((var.into(), value.into()));
        c
    }

    pub(super) fn command(&self, archive: &str, args: &[&str]) -> Command {
        let mut c = Command::new(bin());
        c.arg("--archive")
            .arg(archive)
            .args(args)
            .env("AWS_ENDPOINT_URL", &self.endpoint)
            .env("AWS_ACCESS_KEY_ID", &self.key)
            .env("AWS_SECRET_ACCESS_KEY", &self.secret)
            .env("AWS_REGION", &self.region)
            .env("AWS_ALLOW_HTTP", "true")
            .env("FLORARCH_CACHE_DIR", &self.cache)
            .env_remove("FLORARCH_TEST_PAUSE_AT")
            .env_remove("FLORARCH_MIRROR_MAX_SIZE")
            .envs(self.env.iter().map(|(k, v)| (k, v)));
        c
    }

    /// Runs florarch; with `FLORARCH_TEST_LOG_DIR` set (and `FLORARCH_LOG`, say
    /// `florarch=debug`), each process's stderr is kept there, to trace a race afterwards.
    pub(super) fn run(&self, archive: &str, args: &[&str]) -> Output {
        let o = self.command(archive, args).output().unwrap();
        if let Some(dir) = std::env::var_os("FLORARCH_TEST_LOG_DIR") {
            let machine = self.cache.file_name().unwrap().to_string_lossy();
            let at = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .unwrap()
                .as_nanos();
            let path = Path::new(&dir).join(format!("{at}-{machine}.log"));
            let head = format!("{args:?} exit {}\n", code(&o));
            std::fs::write(path, [head.as_bytes(), &o.stderr].concat()).unwrap();
        }
        o
    }

    pub(super) fn ok(&self, archive: &str, args: &[&str], want: i32) -> String {
        let o = self.run(archive, args);
        assert_eq!(
            code(&o),
            want,
            "florarch --archive {archive} {args:?}\nstdout: {}\nstderr: {}",
            stdout(&o),
            stderr(&o)
        );
        stdout(&o)
    }

    pub(super) fn query(&self, archive: &str, sql: &str, as_of: Option<&str>) -> Vec<String> {
        let mut args = vec!["query", sql, "--format", "csv"];
        if let Some(v) = as_of {
            args.extend(["--as-of", v]);
        }
        self.ok(archive, &args, 0)
            .lines()
            .map(String::from)
            .collect()
    }
}

/// `florarch ingest sensors` of HC-SR04 logs.
pub(super) fn sensor_ingest(logs: &[PathBuf]) -> Vec<String> {
    [
        "ingest",
        "sensors",
        "--kind",
        "ultrasonic",
        "--device",
        "pi",
    ]
    .into_iter()
    .map(String::from)
    .chain(logs.iter().map(|l| l.display().to_string()))
    .collect()
}

pub(super) fn args(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

pub(super) fn versions(log_json: &str) -> Vec<u64> {
    let log: serde_json::Value = serde_json::from_str(log_json).unwrap();
    log.as_array()
        .unwrap()
        .iter()
        .map(|e| e["version"].as_u64().unwrap())
        .collect()
}

/// What both archives must hold alike: readings, sources, quarantine, points per timestep.
pub(super) const CONTENT: [&str; 4] = [
    "SELECT source_sha256, source_line, sensor_id, ts_ns, value, quality FROM sensor_readings ORDER BY source_sha256, source_line, sensor_id",
    "SELECT sha256, status, rows, quarantined FROM sources ORDER BY sha256, status",
    "SELECT source_sha256, line, reason FROM quarantine ORDER BY source_sha256, line",
    "SELECT site, timestep, count(*) AS n, sum(x) AS sx FROM points GROUP BY site, timestep ORDER BY site, timestep",
];
