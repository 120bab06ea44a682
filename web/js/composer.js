// Human push: "The robber is / is not <relation> <reference>", built only from the vocabulary,
// so that rooms take only "inside" and objects and the cop only the four side relations.

const ROOM_RELATIONS = new Set(["inside"]);

/** The references a relation accepts: [{value, label, group}]. */
export function referencesFor(vocab, relation) {
  if (ROOM_RELATIONS.has(relation)) return vocab.rooms.map((r) => ({ value: r, label: r, group: "Rooms" }));
  return [
    ...vocab.objects.map((o) => ({ value: o, label: o, group: "Objects" })),
    ...vocab.cop.map((c) => ({ value: c, label: `the ${c}`, group: "The cop" })),
  ];
}

/** The sentence the server will store (its own text is what "Sent:" shows). */
export function sentence(target, positive, relation, reference) {
  return `The ${target} is ${positive ? "" : "not "}${relation} the ${reference}.`;
}

function option(value, label) {
  const o = document.createElement("option");
  o.value = value;
  o.textContent = label;
  return o;
}

export class Composer {
  /** onSend({positive, relation, reference}) -> Promise<{seq, text}>. */
  constructor(root, vocab, { onSend, enabled = true, disabledReason = "" } = {}) {
    this.root = root;
    this.vocab = vocab;
    this.onSend = onSend;
    root.innerHTML = `
      <form class="composer" aria-label="Tell the robot">
        <select name="target" aria-label="Target"></select>
        <select name="polarity" aria-label="is or is not">
          <option value="true">is</option><option value="false">is not</option>
        </select>
        <select name="relation" aria-label="Relation"></select>
        <select name="reference" aria-label="Reference"></select>
        <button type="submit" class="primary">Send</button>
      </form>
      <div class="preview muted"></div>
      <div class="sent" aria-live="polite"></div>`;
    this.form = root.querySelector("form");
    this.sel = {
      target: this.form.elements.target,
      polarity: this.form.elements.polarity,
      relation: this.form.elements.relation,
      reference: this.form.elements.reference,
    };
    this.preview = root.querySelector(".preview");
    this.sent = root.querySelector(".sent");
    vocab.targets.forEach((t) => this.sel.target.append(option(t, t)));
    vocab.relations.forEach((r) => this.sel.relation.append(option(r, r)));
    this.fillReferences();
    this.sel.relation.addEventListener("change", () => this.fillReferences());
    this.form.addEventListener("change", () => this.updatePreview());
    this.form.addEventListener("submit", (ev) => {
      ev.preventDefault();
      this.send();
    });
    this.setEnabled(enabled, disabledReason);
  }

  fillReferences() {
    const keep = this.sel.reference.value;
    const refs = referencesFor(this.vocab, this.sel.relation.value);
    this.sel.reference.replaceChildren();
    const groups = new Map();
    for (const r of refs) {
      if (!groups.has(r.group)) {
        const g = document.createElement("optgroup");
        g.label = r.group;
        groups.set(r.group, g);
        this.sel.reference.append(g);
      }
      groups.get(r.group).append(option(r.value, r.label));
    }
    if (refs.some((r) => r.value === keep)) this.sel.reference.value = keep;
    this.updatePreview();
  }

  value() {
    return {
      positive: this.sel.polarity.value === "true",
      relation: this.sel.relation.value,
      reference: this.sel.reference.value,
    };
  }

  updatePreview() {
    const v = this.value();
    this.preview.textContent = v.reference ? sentence(this.sel.target.value, v.positive, v.relation, v.reference) : "";
  }

  setEnabled(enabled, reason = "") {
    this.enabled = enabled;
    for (const el of this.form.elements) el.disabled = !enabled;
    if (!enabled) this.preview.textContent = reason || "Statements are off in this condition.";
    else this.updatePreview();
  }

  async send() {
    if (!this.enabled) return;
    const button = this.form.querySelector("button");
    button.disabled = true;
    this.sent.classList.remove("error");
    try {
      const out = await this.onSend(this.value());
      this.sent.textContent = `Sent: ${out.text}`;
    } catch (err) {
      this.sent.classList.add("error");
      this.sent.textContent = `Not sent: ${err.message}`;
    } finally {
      button.disabled = !this.enabled;
    }
  }
}
