//! Before a transaction writes: tables created, tables a killed writer left ahead of their
//! pins restored, and the nullable columns of newer schema versions added; the tables a
//! transaction uses, loaded when it first uses them.

use super::*;

impl<'a> Txn<'a> {
    /// Creates missing tables, restores tables a killed writer left ahead of their pins, and
    /// adds the nullable columns of newer schema versions.
    pub(super) async fn prepare_tables(&mut self) -> Result<()> {
        log::clean_temporaries(&self.archive.log_dir());
        let schemas: Vec<_> = self.archive.schemas().iter().cloned().collect();
        for schema in schemas {
            let name = schema.name.clone();
            let url = self.archive.table_url(&name)?;
            let log_dir = self.archive.table_path(&name).join("_delta_log");
            let exists = log_dir.is_dir();
            // A table the head pins at its latest version and current schema is loaded only
            // when this transaction uses it (`Txn::table`): a killed writer's leftovers start
            // with the version after the pin, so one file test finds them. A nightly run then
            // opens the few tables it writes, not every table of the archive.
            if let Some(pin) = self.pins.get(&name) {
                let next = log_dir.join(format!("{:020}.json", pin.delta_version + 1));
                if exists && pin.schema_version == schema.version && !next.exists() {
                    continue;
                }
            }
            let mut table = if exists {
                delta::load(&name, url.clone(), None).await?
            } else {
                delta::create_table(url.clone(), &schema).await?
            };
            // A table never pinned was created by a writer that died before its commit:
            // its version 0 (the empty create) is the content to keep.
            let pin = self.pins.get(&name).copied().unwrap_or(TablePin {
                delta_version: 0,
                schema_version: schema.version,
            });
            if pin.schema_version > schema.version {
                return Err(ArchiveError::Invalid(format!(
                    "table {name} has schema version {}, newer than this florarch's {}; upgrade florarch",
                    pin.schema_version, schema.version
                )));
            }
            let latest = delta::version_of(&table);
            if latest > pin.delta_version {
                let pinned = delta::load(&name, url.clone(), Some(pin.delta_version)).await?;
                let (now, then) = (
                    delta::active_files(&name, &table).await?,
                    delta::active_files(&name, &pinned).await?,
                );
                if !delta::same_files(&now, &then) {
                    table =
                        delta::restore(&name, table, pin.delta_version, self.version, &self.run_id)
                            .await?;
                    let msg = format!(
                        "table {name}: versions {}..={latest} were left by an interrupted writer and never committed to the archive; restored the content of version {}",
                        pin.delta_version + 1,
                        pin.delta_version
                    );
                    tracing::warn!("{msg}");
                    self.repaired.push(msg);
                    crash::point(&format!("after-restore:{name}"));
                }
            }
            let properties_set;
            (table, properties_set) =
                delta::sync_properties(table, &schema, self.version, &self.run_id).await?;
            if properties_set {
                tracing::info!(
                    "table {name}: schema version {} keeps statistics of {}",
                    schema.version,
                    schema
                        .stats_columns
                        .as_deref()
                        .unwrap_or_default()
                        .join(", ")
                );
            }
            let mut reset = false;
            let rewrite = if !exists || schema.derived {
                None
            } else if delta::partition_columns(&name, &table)? != schema.partition_by {
                Some(Rewrite::Partitions)
            } else {
                let retyped = schema.migrated_columns_since(&delta::columns(&name, &table)?);
                (!retyped.is_empty()).then_some(Rewrite::Types(retyped))
            };
            if let Some(why) = rewrite {
                let message;
                (table, message) = self.rewrite(table, &schema, why).await?;
                tracing::info!("{message}");
                self.repaired.push(message);
                reset = true;
            }
            let current = delta::columns(&name, &table)?;
            let added = match schema.added_columns_since(&current) {
                Ok(added) => added,
                Err(e) if schema.derived => {
                    table = delta::reset_schema(table, &schema, self.version, &self.run_id).await?;
                    let msg = format!(
                        "table {name}: schema version {} replaces the derived table's columns ({e}); the next derivation fills it",
                        schema.version
                    );
                    tracing::info!("{msg}");
                    self.repaired.push(msg);
                    reset = true;
                    vec![]
                }
                Err(e) => return Err(e.into()),
            };
            if !added.is_empty() {
                table =
                    delta::add_columns(&name, table, &added, self.version, &self.run_id).await?;
                tracing::info!(
                    "table {name}: schema version {} adds column(s) {}",
                    schema.version,
                    added
                        .iter()
                        .map(|c| c.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                );
            }
            let changed = delta::version_of(&table) != latest
                || !exists
                || !added.is_empty()
                || reset
                || properties_set;
            let delta_version = if changed {
                delta::version_of(&table)
            } else {
                pin.delta_version
            };
            self.pins.insert(
                name.clone(),
                TablePin {
                    delta_version,
                    schema_version: schema.version,
                },
            );
            self.tables.insert(name, table);
        }
        Ok(())
    }

    /// A table of the archive as this transaction sees it, loaded on first use.
    pub(super) async fn table(&mut self, name: &str) -> Result<&mut DeltaTable> {
        if !self.pins.contains_key(name) {
            return Err(ArchiveError::UnknownTable(name.to_string()));
        }
        if !self.tables.contains_key(name) {
            let table = delta::load(name, self.archive.table_url(name)?, None).await?;
            self.tables.insert(name.to_string(), table);
        }
        Ok(self.tables.get_mut(name).expect("loaded above"))
    }
}
