// The forms' bounds and defaults from the station's OpenAPI schema (/openapi.json), so the page
// repeats none of the limits that teleop_core.params defines once: every number input named like
// a property of a schema model gets that property's min, max and range (shown after its label)
// and, where the form asks for it, the default as its value. The server validates either way.

function resolve(spec, s) {
  while (s && s.$ref) s = spec.components.schemas[s.$ref.split("/").pop()];
  return s;
}

// The numeric branch of a property (a nullable field is anyOf [number, null]).
function numeric(spec, s) {
  s = resolve(spec, s);
  if (s && s.anyOf) s = s.anyOf.map((x) => resolve(spec, x)).find((x) => x && (x.type === "number" || x.type === "integer"));
  return s && (s.type === "number" || s.type === "integer") ? s : null;
}

// The schema of a dotted field ("b.speed") of a model, or null.
export function fieldSchema(spec, model, field) {
  let s = spec.components.schemas[model];
  for (const key of field.split(".")) {
    s = resolve(spec, s);
    if (s && s.anyOf) s = s.anyOf.map((x) => resolve(spec, x)).find((x) => x && x.properties);
    s = s && s.properties ? s.properties[key] : null;
    if (!s) return null;
  }
  return numeric(spec, s);
}

// "[0, 5]", "(1, 600]": the interval the field accepts.
export function interval(s) {
  const lo = s.minimum ?? s.exclusiveMinimum;
  const hi = s.maximum ?? s.exclusiveMaximum;
  if (lo === undefined && hi === undefined) return "";
  const left = s.minimum !== undefined ? "[" : "(";
  const right = s.maximum !== undefined ? "]" : ")";
  return `${left}${lo ?? "-∞"}, ${hi ?? "∞"}${right}`;
}

function apply(spec, model, input, { withDefault }) {
  const s = fieldSchema(spec, model, input.name);
  if (!s) return;
  const lo = s.minimum ?? s.exclusiveMinimum;
  const hi = s.maximum ?? s.exclusiveMaximum;
  if (lo !== undefined) input.min = String(lo);
  if (hi !== undefined) input.max = String(hi);
  const range = interval(s);
  input.title = s.description ? `${s.description}: ${range}` : range;
  const label = input.closest("label");
  if (label && range && !label.querySelector(".range")) {
    const span = document.createElement("span");
    span.className = "range";
    span.textContent = range;
    input.before(span, " ");
  }
  if (withDefault && s.default !== undefined && input.value === "") input.value = String(s.default);
}

// Bounds on the configuration forms (model LiveConfig); bounds and defaults on the run form
// (model RunRequest). Resolves false when the schema could not be read.
export async function applySchema(configForms, runForm) {
  let spec;
  try {
    const res = await fetch("/openapi.json", { cache: "no-store" });
    if (!res.ok) return false;
    spec = await res.json();
  } catch {
    return false;
  }
  for (const form of configForms) {
    for (const input of form.querySelectorAll('input[type="number"]')) {
      apply(spec, "LiveConfig", input, { withDefault: false });
    }
  }
  for (const input of runForm.querySelectorAll('input[type="number"]')) {
    apply(spec, "RunRequest", input, { withDefault: true });
  }
  document.body.dataset.schema = "applied";
  return true;
}
