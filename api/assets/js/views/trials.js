// Trials: what each stored trial holds (samples, rate, segments, joints, calibrations and
// their protocol group), and a form to submit a trial directory; the service validates it
// exactly as `kftune validate` does and lists every problem when it refuses it.

import { del, getList, postForm } from "../api.js";
import { errorBox, fmt, fmtTime, h, tableBlock } from "../dom.js";

export async function render(root, _match, ctx) {
  const list = await getList("/api/trials", ctx);
  root.append(
    h("h1", {}, "Trials"),
    h("p", { class: "lead" }, "Every stored trial passed all of the import's checks (those kftune validate runs) when it was submitted; a refused trial leaves nothing stored."),
  );
  root.append(tableBlock(trialTable(list, ctx), { filename: "trials.csv" }));
  root.append(uploadForm(ctx));
}

function trialTable(list, ctx) {
  const head = ["Id", "Name", "Source", "Samples", "Rate (Hz)", "Duration (s)", "Segments", "Joints", "Calibrations", "Reference", "Validation", "Added", ""];
  return h(
    "table",
    { class: "data", dataset: { testid: "trials" } },
    h("thead", {}, h("tr", {}, head.map((t) => h("th", {}, t)))),
    h(
      "tbody",
      {},
      list.length === 0 ? h("tr", {}, h("td", { colspan: head.length }, "No trials yet.")) : null,
      list.map((t) => {
        const s = t.summary || {};
        return h(
          "tr",
          { dataset: { trialId: t.id } },
          h("td", { class: "num" }, t.id),
          h("td", {}, h("strong", {}, t.name), s.metadata && Object.keys(s.metadata).length ? h("div", { class: "muted small" }, metadataText(s.metadata)) : null),
          h("td", {}, t.source),
          h("td", { class: "num" }, s.samples),
          h("td", { class: "num" }, fmt(s.sample_rate_hz, 1)),
          h("td", { class: "num" }, fmt(s.duration_s, 1)),
          h("td", { class: "chips" }, (s.segments || []).map((x) => h("span", {}, x))),
          h("td", { class: "chips" }, (s.joints || []).map((x) => h("span", {}, x))),
          h("td", { class: "chips" }, (s.calibrations || []).map((c) => h("span", { title: `protocol: ${c.protocol}` }, `${c.name} (${c.protocol})`))),
          h("td", {}, s.has_truth ? "optical + true angles" : "optical"),
          h("td", { class: "small" }, `valid: ${s.samples} samples × ${(s.segments || []).length} IMUs, ${s.imu_format || "physical"} IMU data`),
          h("td", { class: "small" }, fmtTime(t.created_at)),
          h("td", {}, deleteButton(t, ctx)),
        );
      }),
    ),
  );
}

/** Delete a trial; the service refuses (and says which studies) while a study uses it. */
function deleteButton(trial, ctx) {
  const status = h("div", { class: "small bad" });
  const button = h("button", {
    class: "secondary",
    type: "button",
    dataset: { testid: "delete-trial" },
    onclick: async () => {
      if (!window.confirm(`Delete trial ${trial.id} (${trial.name})?`)) return;
      try {
        await del(`/api/trials/${trial.id}`);
        ctx.rerender();
      } catch (error) {
        status.textContent = error.message;
      }
    },
  }, "Delete");
  return h("div", {}, button, status);
}

function metadataText(metadata) {
  return Object.entries(metadata)
    .slice(0, 4)
    .map(([k, v]) => `${k}: ${typeof v === "object" ? JSON.stringify(v) : v}`)
    .join(" · ");
}

/** Submit a trial directory (manifest + CSV + calibration files) as multipart. */
function uploadForm(ctx) {
  const input = h("input", { type: "file", name: "directory", webkitdirectory: true, multiple: true });
  const status = h("div");
  const form = h(
    "form",
    {
      class: "card inline",
      dataset: { testid: "upload-trial" },
      onsubmit: async (e) => {
        e.preventDefault();
        status.replaceChildren();
        try {
          const body = multipartFromDirectory([...input.files]);
          const created = await postForm("/api/trials", body, ctx);
          status.append(h("p", {}, `Stored trial ${created.id} (${created.name}).`));
          ctx.rerender();
        } catch (error) {
          status.append(errorBox(error));
        }
      },
    },
    h("label", {}, "Submit a trial directory (trial.toml or trial.json with its CSV and calibration files)", input),
    h("button", { type: "submit" }, "Validate and store"),
  );
  return h("div", {}, h("h2", {}, "Submit a trial"), form, status);
}

export function multipartFromDirectory(files) {
  if (files.length === 0) throw new Error("Choose a trial directory first.");
  // Paths arrive as "DIR/sub/file"; the manifest names files relative to DIR.
  const relative = (f) => (f.webkitRelativePath || f.name).split("/").slice(1).join("/") || f.name;
  const manifest = files.find((f) => ["trial.toml", "trial.json"].includes(relative(f)));
  if (!manifest) throw new Error("The directory has no trial.toml or trial.json at its top.");
  const form = new FormData();
  form.append("manifest", manifest, relative(manifest));
  for (const f of files) if (f !== manifest) form.append(relative(f), f, relative(f));
  return form;
}
