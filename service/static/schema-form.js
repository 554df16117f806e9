// A form generated from a JSON Schema object (a method's or simplifier's `parameters`
// from /v1/methods or /v1/simplifiers), so new parameters appear without touching the page.
//
// Client-side checks are deliberately absent: values go to the server as typed and its
// 422 names the offending field, so the page shows exactly what the API says.

// The schema of one property with `anyOf: [{...}, {type: "null"}]` (pydantic's Optional)
// collapsed to the non-null branch.
function effective(prop) {
  const branches = (prop.anyOf || []).filter((b) => b.type !== "null");
  return branches.length === 1 ? { ...branches[0], ...prop, anyOf: undefined } : prop;
}

function fmt(value) {
  return Array.isArray(value) ? value.join(", ") : value === null ? "" : String(value);
}

function describeLimits(p) {
  const parts = [];
  if (p.minimum !== undefined) parts.push(`≥ ${p.minimum}`);
  if (p.exclusiveMinimum !== undefined) parts.push(`> ${p.exclusiveMinimum}`);
  if (p.maximum !== undefined) parts.push(`≤ ${p.maximum}`);
  if (p.exclusiveMaximum !== undefined) parts.push(`< ${p.exclusiveMaximum}`);
  return parts.join(", ");
}

function makeInput(p, value) {
  if (p.enum) {
    const select = document.createElement("select");
    for (const option of p.enum) select.add(new Option(String(option), String(option)));
    select.value = String(value);
    return select;
  }
  const input = document.createElement("input");
  if (p.type === "boolean") {
    input.type = "checkbox";
    input.checked = Boolean(value);
  } else if (p.type === "number" || p.type === "integer") {
    input.type = "number";
    input.step = p.type === "integer" ? "1" : "any";
    input.value = fmt(value);
  } else {
    // Strings, arrays of numbers ("2, 3, 4") and anything else as text.
    input.type = "text";
    input.value = p.type === "array" || p.type === "string" ? fmt(value)
      : JSON.stringify(value);
  }
  return input;
}

// Text back to the value the schema wants. Unparseable text is returned as typed, so that
// the server rejects it and names the field.
function parse(p, input) {
  if (p.type === "boolean") return input.checked;
  const text = input.value.trim();
  if (p.enum) return p.enum.find((v) => String(v) === text) ?? text;
  if (p.type === "number" || p.type === "integer") return text === "" ? undefined : Number(text);
  if (p.type === "array") {
    if (text === "") return [];
    const items = text.split(/[\s,]+/).filter(Boolean);
    const numeric = ["number", "integer"].includes(p.items?.type);
    return numeric ? items.map((t) => (Number.isFinite(Number(t)) ? Number(t) : t)) : items;
  }
  if (p.type === "string") return text;
  try {
    return JSON.parse(text);
  } catch {
    return text;
  }
}

/** Build the fields of `schema` into `container`; `defaults` fills them.
 *  Returns {changed(): the values that differ from the defaults, reset()}. */
export function schemaForm(container, schema, defaults, idPrefix) {
  container.replaceChildren();
  const fields = [];
  for (const [name, raw] of Object.entries(schema.properties || {})) {
    const p = effective(raw);
    const value = defaults[name] ?? p.default;
    const row = document.createElement("div");
    row.className = "field";
    const label = document.createElement("label");
    const input = makeInput(p, value);
    input.id = `${idPrefix}-${name}`;
    input.name = name;
    input.dataset.param = name;
    label.htmlFor = input.id;
    label.textContent = p.title || name;
    const hint = document.createElement("small");
    const limits = describeLimits(p);
    hint.textContent = `default ${fmt(value) || "none"}${limits ? ` · ${limits}` : ""}`;
    row.title = p.description || "";
    if (p.type === "boolean") row.append(input, label, hint);
    else row.append(label, input, hint);
    container.append(row);
    fields.push({ name, p, input, value });
  }
  return {
    changed() {
      const out = {};
      for (const { name, p, input, value } of fields) {
        const v = parse(p, input);
        if (v !== undefined && JSON.stringify(v) !== JSON.stringify(value)) out[name] = v;
      }
      return out;
    },
    reset() {
      for (const f of fields) {
        const fresh = makeInput(f.p, f.value);
        if (f.p.type === "boolean") f.input.checked = fresh.checked;
        else f.input.value = fresh.value;
      }
    },
  };
}
