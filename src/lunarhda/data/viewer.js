// lunarhda view: draws the layers of the page's JSON on a canvas at their extents and the
// sites on top (hover: their properties). No library, no network.
"use strict";
(function () {
  var body = document.body;
  function fail(msg) {
    body.setAttribute("data-error", String(msg));
    console.error("lunarhda view: " + msg);
  }
  window.addEventListener("error", function (e) { fail(e.message); });
  var data = JSON.parse(document.getElementById("lunarhda-data").textContent);
  var canvas = document.getElementById("map"), ctx = canvas.getContext("2d");
  var tip = document.getElementById("tip"), cursor = document.getElementById("cursor");
  var LABELS = data.labels || {}, UNIT = data.xy_unit || "m";
  var SKIP = {label: 1, x: 1, y: 1, layer: 1, marker: 1};
  var active = 0, view = null, hot = -1;

  function fmt(v) {
    if (v === null || v === undefined) return "n/a";
    if (typeof v !== "number") return String(v);
    var a = Math.abs(v);
    if (a >= 1000) return v.toFixed(1);
    return a !== 0 && a < 1e-3 ? v.toExponential(2) : String(+v.toPrecision(4));
  }
  function shown(s) { return !s.layer || s.layer === data.layers[active].name; }
  function fit() {            // the active layer (and its sites) fills the canvas
    var b = data.layers[active].bounds;
    var sc = Math.min(canvas.width / (b[2] - b[0]), canvas.height / (b[3] - b[1])) * 0.96;
    view = {cx: (b[0] + b[2]) / 2, cy: (b[1] + b[3]) / 2, s: sc};
  }
  function mark(shape, u, v, r) {      // a site's marker: circle (default), square or diamond
    ctx.beginPath();
    if (shape === "square") {
      ctx.rect(u - r, v - r, 2 * r, 2 * r);
    } else if (shape === "diamond") {
      ctx.moveTo(u, v - 1.3 * r); ctx.lineTo(u + 1.3 * r, v); ctx.lineTo(u, v + 1.3 * r); ctx.lineTo(u - 1.3 * r, v);
      ctx.closePath();
    } else {
      ctx.arc(u, v, r, 0, 2 * Math.PI);
    }
  }
  function px(x, y) { return [canvas.width / 2 + (x - view.cx) * view.s, canvas.height / 2 - (y - view.cy) * view.s]; }
  function world(u, v) { return [view.cx + (u - canvas.width / 2) / view.s, view.cy - (v - canvas.height / 2) / view.s]; }

  function draw() {
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, canvas.width, canvas.height);
    var L = data.layers[active], b = L.bounds, p0 = px(b[0], b[3]), p1 = px(b[2], b[1]);
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(L.img, p0[0], p0[1], p1[0] - p0[0], p1[1] - p0[1]);
    data.sites.forEach(function (s, i) {
      if (!shown(s)) return;
      var p = px(s.x, s.y);
      mark(s.marker, p[0], p[1], i === hot ? 7 : 4.5);
      ctx.fillStyle = i === hot ? "#ff2d2d" : "#ffffff";
      ctx.strokeStyle = "#000";
      ctx.lineWidth = 1.5;
      ctx.fill();
      ctx.stroke();
      if (s.label.length <= 4) {          // the ranks of a map's sites
        ctx.fillStyle = "#000";
        ctx.font = "bold 11px sans-serif";
        ctx.fillText(s.label.slice(1), p[0] + 7, p[1] - 6);
      }
    });
  }
  function colourbar() {
    var L = data.layers[active], el = document.getElementById("colourbar");
    el.innerHTML = "";
    var img = new Image();
    img.src = L.colourbar;
    img.alt = "colour bar of " + L.name;
    var t = document.createElement("div");
    t.className = "ticks";
    [L.vmin, (L.vmin + L.vmax) / 2, L.vmax].forEach(function (v) {
      var s = document.createElement("span"); s.textContent = fmt(v); t.appendChild(s);
    });
    var u = document.createElement("div");
    u.textContent = L.title + (L.units ? " [" + L.units + "]" : "");
    el.appendChild(img); el.appendChild(t); el.appendChild(u);
  }
  function select(i) {
    active = i;
    fit();
    colourbar();
    document.querySelectorAll("#sites tr.site").forEach(function (tr) {
      tr.hidden = !shown(data.sites[+tr.getAttribute("data-site")]);     // the shown terrain's sites only
    });
    draw();
  }
  function describe(s) {
    var lines = ["<b>" + s.label + "</b>", "x " + fmt(s.x) + ", y " + fmt(s.y) + " " + UNIT];
    Object.keys(s).forEach(function (k) {
      if (!SKIP[k]) lines.push((LABELS[k] || k) + ": " + fmt(s[k]));
    });
    return lines.join("<br>");
  }
  function nearest(u, v) {
    var best = -1, bd = 10;
    data.sites.forEach(function (s, i) {
      if (!shown(s)) return;
      var p = px(s.x, s.y), d = Math.hypot(p[0] - u, p[1] - v);
      if (d < bd) { bd = d; best = i; }
    });
    return best;
  }
  function setHot(i, ev) {
    hot = i;
    document.querySelectorAll("#sites tr.site").forEach(function (tr) {
      tr.classList.toggle("hot", +tr.getAttribute("data-site") === i);
    });
    if (i >= 0 && ev) {
      tip.innerHTML = describe(data.sites[i]);
      tip.hidden = false;
      tip.style.left = (ev.clientX + 14) + "px";
      tip.style.top = (ev.clientY + 10) + "px";
    } else {
      tip.hidden = true;
    }
    draw();
  }

  function build() {
    var box = document.getElementById("layers");
    data.layers.forEach(function (L, i) {
      var lab = document.createElement("label"), r = document.createElement("input");
      r.type = "radio"; r.name = "layer"; r.value = L.name; r.checked = i === 0;
      r.addEventListener("change", function () { select(i); });
      lab.className = "layer";
      lab.setAttribute("data-layer", L.name);
      lab.title = L.title;
      lab.appendChild(r);
      lab.appendChild(document.createTextNode(" " + L.name + (L.units ? " [" + L.units + "]" : "")));
      box.appendChild(lab);
    });
    var table = document.getElementById("sites");
    var cols = data.columns.map(function (c) { return c[0]; });
    var head = document.createElement("tr");
    [["label", "site"]].concat(data.columns).forEach(function (c) {
      var th = document.createElement("th"); th.textContent = c[1]; th.title = LABELS[c[0]] || c[0];
      head.appendChild(th);
    });
    table.appendChild(head);
    data.sites.forEach(function (s, i) {
      var tr = document.createElement("tr");
      tr.className = "site";
      tr.setAttribute("data-site", i);
      [s.label].concat(cols.map(function (c) { return c in s ? fmt(s[c]) : ""; })).forEach(function (v) {
        var td = document.createElement("td"); td.textContent = v; tr.appendChild(td);
      });
      tr.title = describe(s).replace(/<br>/g, "\n").replace(/<\/?b>/g, "");
      tr.addEventListener("mouseenter", function () { setHot(i, null); });
      tr.addEventListener("mouseleave", function () { setHot(-1, null); });
      tr.addEventListener("click", function () { view.cx = s.x; view.cy = s.y; draw(); });
      table.appendChild(tr);
    });
    if (!data.sites.length) {
      var tr = document.createElement("tr"), td = document.createElement("td");
      td.textContent = "no site (no safe site was found)"; td.colSpan = cols.length + 1; tr.appendChild(td); table.appendChild(tr);
    }
    var leg = document.getElementById("legend");
    data.legend.forEach(function (e) {      // which marker is which kind of site
      var item = document.createElement("div"), c = document.createElement("canvas");
      item.className = "entry"; item.setAttribute("data-marker", e[0]);
      c.width = 16; c.height = 16;
      var g = c.getContext("2d");
      g.beginPath();
      if (e[0] === "square") g.rect(3.5, 3.5, 9, 9);
      else if (e[0] === "diamond") { g.moveTo(8, 2); g.lineTo(14, 8); g.lineTo(8, 14); g.lineTo(2, 8); g.closePath(); }
      else g.arc(8, 8, 4.5, 0, 2 * Math.PI);
      g.fillStyle = "#fff"; g.strokeStyle = "#000"; g.lineWidth = 1.5; g.fill(); g.stroke();
      item.appendChild(c); item.appendChild(document.createTextNode(" " + e[1]));
      leg.appendChild(item);
    });
    var drag = null;
    canvas.addEventListener("mousedown", function (e) { drag = [e.clientX, e.clientY, view.cx, view.cy]; });
    window.addEventListener("mouseup", function () { drag = null; });
    canvas.addEventListener("mousemove", function (e) {
      var r = canvas.getBoundingClientRect(), u = (e.clientX - r.left) * canvas.width / r.width,
          v = (e.clientY - r.top) * canvas.height / r.height, w = world(u, v);
      cursor.textContent = "x " + fmt(w[0]) + "  y " + fmt(w[1]) + " " + UNIT + (data.crs ? "  (" + data.crs + ")" : "");
      if (drag) {
        view.cx = drag[2] - (e.clientX - drag[0]) / view.s;
        view.cy = drag[3] + (e.clientY - drag[1]) / view.s;
        draw();
        return;
      }
      var i = nearest(u, v);
      setHot(i, i >= 0 ? e : null);
    });
    canvas.addEventListener("mouseleave", function () { setHot(-1, null); });
    canvas.addEventListener("wheel", function (e) {
      e.preventDefault();
      var r = canvas.getBoundingClientRect(), u = (e.clientX - r.left) * canvas.width / r.width,
          v = (e.clientY - r.top) * canvas.height / r.height, w = world(u, v), k = e.deltaY < 0 ? 1.25 : 0.8;
      view.s *= k;
      view.cx = w[0] - (w[0] - view.cx) / k;
      view.cy = w[1] - (w[1] - view.cy) / k;
      draw();
    }, {passive: false});
    canvas.addEventListener("dblclick", function () { fit(); draw(); });
  }

  try {
    if (!data.layers.length) throw new Error("the result has no layer to show");
    build();
    var pending = data.layers.length;
    data.layers.forEach(function (L) {
      L.img = new Image();
      L.img.onload = function () {
        if (--pending === 0) {
          select(0);
          body.setAttribute("data-layers", data.layers.map(function (l) { return l.name; }).join(" "));
          body.setAttribute("data-sites", String(data.sites.length));
          body.setAttribute("data-ready", "1");
        }
      };
      L.img.onerror = function () { fail("layer " + L.name + ": its image does not decode"); };
      L.img.src = L.png;
    });
  } catch (e) {
    fail(e.message);
  }
})();
